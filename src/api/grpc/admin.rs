//! gRPC adapter: `loopd.v1.Admin` (token management) over the service layer.

use std::time::Instant;

use loopd_proto::v1 as pb;
use loopd_proto::v1::admin_server::{Admin, AdminServer};
use tonic::{Request, Response, Status};

use super::GrpcApi;
use crate::auth::{NewToken, Role, TokenRecord};
use crate::error::Error;

impl GrpcApi {
    /// The `Admin` service over the same adapter.
    pub fn into_admin_server(self) -> AdminServer<Self> {
        AdminServer::new(self)
    }
}

/// A wire role as the domain's; `ROLE_UNSPECIFIED` or an unknown value is an invalid argument.
pub fn role_in(r: i32) -> Result<Role, Error> {
    match pb::Role::try_from(r) {
        Ok(pb::Role::Admin) => Ok(Role::Admin),
        Ok(pb::Role::Robot) => Ok(Role::Robot),
        Ok(pb::Role::Viewer) => Ok(Role::Viewer),
        Ok(pb::Role::Unspecified) | Err(_) => Err(Error::invalid(
            "role",
            "must be ROLE_ADMIN, ROLE_ROBOT or ROLE_VIEWER",
        )),
    }
}

/// A domain role on the wire.
pub fn role_out(r: Role) -> pb::Role {
    match r {
        Role::Admin => pb::Role::Admin,
        Role::Robot => pb::Role::Robot,
        Role::Viewer => pb::Role::Viewer,
    }
}

/// A token record on the wire.
pub fn token_out(t: &TokenRecord) -> pb::Token {
    pb::Token {
        id: t.id.clone(),
        name: t.name.clone(),
        role: role_out(t.role) as i32,
        maps: t.maps.clone(),
        created_at: t.created_at,
        expires_at: t.expires_at,
        revoked_at: t.revoked_at,
    }
}

#[tonic::async_trait]
impl Admin for GrpcApi {
    async fn create_token(
        &self,
        req: Request<pb::CreateTokenRequest>,
    ) -> Result<Response<pb::CreatedToken>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let q = req.into_inner();
        let r = match role_in(q.role) {
            Ok(role) => self
                .service
                .create_token(
                    &who,
                    NewToken {
                        name: q.name,
                        role,
                        maps: q.maps,
                        expires_at: q.expires_at,
                    },
                )
                .await
                .map(|i| pb::CreatedToken {
                    token: Some(token_out(&i.record)),
                    bearer: i.token,
                }),
            Err(e) => Err(e),
        };
        self.timed("CreateToken", t, r)
    }

    async fn list_tokens(
        &self,
        req: Request<pb::ListTokensRequest>,
    ) -> Result<Response<pb::ListTokensResponse>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let r = self
            .service
            .list_tokens(&who)
            .await
            .map(|v| pb::ListTokensResponse {
                tokens: v.iter().map(token_out).collect(),
            });
        self.timed("ListTokens", t, r)
    }

    async fn revoke_token(
        &self,
        req: Request<pb::RevokeTokenRequest>,
    ) -> Result<Response<pb::Token>, Status> {
        let t = Instant::now();
        let who = self.caller(&req).await?;
        let r = self
            .service
            .revoke_token(&who, &req.into_inner().id)
            .await
            .map(|t| token_out(&t));
        self.timed("RevokeToken", t, r)
    }
}

/// A token record from the wire (the CLI's view of the Admin API's answers).
pub fn token_in(t: pb::Token) -> Result<TokenRecord, Error> {
    Ok(TokenRecord {
        role: role_in(t.role)?,
        id: t.id,
        name: t.name,
        maps: t.maps,
        created_at: t.created_at,
        expires_at: t.expires_at,
        revoked_at: t.revoked_at,
    })
}
