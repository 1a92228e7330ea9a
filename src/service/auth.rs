//! Authentication (a bearer value to a [`Principal`]) and token management, for both protocols.

use std::sync::atomic::{AtomicBool, Ordering};

use super::{Service, blocking};
use crate::auth::{
    Access, AuthMode, BearerToken, Denial, IssuedToken, NewToken, Principal, Role, TokenRecord,
};
use crate::error::{Error, Result};
use crate::store::{Store, unix_now};

/// Whether requests must carry a token, decided from `[server.auth] mode`.
#[derive(Debug)]
pub struct AuthState {
    mode: AuthMode,
    /// Latched: once required (`auto` with a token in the store), required until restart.
    required: AtomicBool,
    /// When the store was last asked whether it holds a token (Unix seconds): an open server
    /// asks at most once per [`TOKEN_CHECK_EVERY_SECS`], not on every request.
    checked_at: std::sync::Mutex<f64>,
    /// Bumped by every revocation through this server, so open streams re-check their token.
    revocations: tokio::sync::watch::Sender<u64>,
}

/// How often an open (`auto`, no token yet) server looks for a token created offline, seconds.
pub const TOKEN_CHECK_EVERY_SECS: f64 = 1.0;

/// How often an open stream re-checks its token (revoked offline, or expired), seconds.
pub const STREAM_TOKEN_CHECK_SECS: u64 = 10;

impl AuthState {
    /// `mode`, on a server that listens beyond loopback when `exposed`.
    pub fn new(mode: AuthMode, exposed: bool) -> Self {
        let required = match mode {
            AuthMode::Required => true,
            AuthMode::Off => false,
            AuthMode::Auto => exposed,
        };
        AuthState {
            mode,
            required: AtomicBool::new(required),
            checked_at: std::sync::Mutex::new(f64::NEG_INFINITY),
            revocations: tokio::sync::watch::Sender::new(0),
        }
    }

    /// Changes whenever a token is revoked through this server.
    pub fn revocations(&self) -> tokio::sync::watch::Receiver<u64> {
        self.revocations.subscribe()
    }

    /// Whether the store should be asked for tokens now (at most once per
    /// [`TOKEN_CHECK_EVERY_SECS`]); records the time when it says yes.
    fn due_for_token_check(&self, now: f64) -> bool {
        let mut at = crate::sync::lock(&self.checked_at);
        if now - *at >= TOKEN_CHECK_EVERY_SECS {
            *at = now;
            true
        } else {
            false
        }
    }

    /// The configured mode.
    pub fn mode(&self) -> AuthMode {
        self.mode
    }
}

impl Default for AuthState {
    fn default() -> Self {
        AuthState::new(AuthMode::Auto, false)
    }
}

const HOW_TO_CREATE: &str = "create one with `loopd token create --role robot --map MAP` on the \
     server's data directory (or ask its administrator)";

/// The answer to an operation `who` may not do; a hidden map reads as `kind` `id` not found.
pub fn denied(d: Denial, kind: &'static str, id: &str) -> Error {
    match d {
        Denial::Hidden => Error::NotFound {
            kind,
            id: id.to_string(),
        },
        Denial::Forbidden(m) => Error::PermissionDenied(m),
    }
}

/// Checks a new token's fields.
fn validate_new_token(t: &NewToken, now: f64) -> Result<()> {
    if !crate::validate::is_name(&t.name) {
        return Err(Error::invalid("name", "must be 1 to 200 characters"));
    }
    match t.role {
        Role::Admin if !t.maps.is_empty() => {
            return Err(Error::invalid(
                "maps",
                "an admin token applies to every map; leave the maps out",
            ));
        }
        Role::Robot if t.maps.is_empty() => {
            return Err(Error::invalid(
                "maps",
                "a robot token needs at least one map (--map NAME, repeatable)",
            ));
        }
        _ => {}
    }
    for (i, m) in t.maps.iter().enumerate() {
        if !crate::validate::is_name(m) {
            return Err(Error::invalid(
                format!("maps[{i}]"),
                "must be 1 to 200 characters",
            ));
        }
    }
    if let Some(e) = t.expires_at
        && !(e.is_finite() && e > now)
    {
        return Err(Error::invalid(
            "expires_at",
            "must be a time in the future (seconds since the Unix epoch)",
        ));
    }
    Ok(())
}

/// Creates a token in `store` (the offline `loopd token create` and the admin API).
pub fn issue_token(store: &Store, t: NewToken) -> Result<IssuedToken> {
    let bearer = BearerToken::generate();
    let record = store_token(store, t, &bearer)?;
    Ok(IssuedToken {
        record,
        token: bearer.expose(),
    })
}

/// Stores a token whose value was made elsewhere (`loopd token generate`, kept in a Kubernetes
/// Secret): idempotent, so that a deployment can import it on every start. The same value with
/// the same role and maps again is `Ok((record, false))`; the same id with another secret, role
/// or maps, or a revoked one, is refused.
pub fn import_token(
    store: &Store,
    t: NewToken,
    bearer: &BearerToken,
) -> Result<(TokenRecord, bool)> {
    let Some((existing, digest)) = store.token(&bearer.id)? else {
        return Ok((store_token(store, t, bearer)?, true));
    };
    let refuse = |why: &str| {
        Err(Error::AlreadyExists {
            kind: "token",
            id: bearer.id.clone(),
            reason: format!("it {why}; generate a new value (loopd token generate)"),
        })
    };
    let maps = sorted_maps(t.maps);
    if !bearer.matches(&digest) {
        refuse("has another secret")
    } else if existing.revoked_at.is_some() {
        refuse("was revoked")
    } else if existing.role != t.role || existing.maps != maps || existing.name != t.name {
        refuse(&format!(
            "has another name, role or maps ({}, {}, [{}])",
            existing.name,
            existing.role,
            existing.maps.join(", ")
        ))
    } else {
        Ok((existing, false))
    }
}

/// A token's maps as stored: sorted, each once.
fn sorted_maps(mut maps: Vec<String>) -> Vec<String> {
    maps.sort();
    maps.dedup();
    maps
}

/// Validates `t` and stores it under `bearer`'s id and secret digest.
fn store_token(store: &Store, t: NewToken, bearer: &BearerToken) -> Result<TokenRecord> {
    let now = unix_now();
    validate_new_token(&t, now)?;
    let maps = sorted_maps(t.maps);
    let record = TokenRecord {
        id: bearer.id.clone(),
        name: t.name,
        role: t.role,
        maps,
        created_at: now,
        expires_at: t.expires_at,
        revoked_at: None,
    };
    store.insert_token(&record, &bearer.secret_digest())?;
    Ok(record)
}

/// Revokes token `id` in `store`; an unknown id is `NotFound`, an already revoked one is fine.
pub fn revoke_token(store: &Store, id: &str) -> Result<TokenRecord> {
    store
        .revoke_token(id, unix_now())?
        .ok_or_else(|| Error::NotFound {
            kind: "token",
            id: id.to_string(),
        })?;
    store
        .token(id)?
        .map(|(t, _)| t)
        .ok_or_else(|| Error::Internal(format!("token {id} vanished after its revocation")))
}

/// Checks a bearer value against the store.
fn verify(store: &Store, value: &str) -> Result<Principal> {
    let bearer = BearerToken::from_header(value)
        .map_err(|e| Error::Unauthenticated(format!("{e}; {HOW_TO_CREATE}")))?;
    let Some((record, digest)) = store.token(&bearer.id)? else {
        return Err(Error::Unauthenticated(format!(
            "unknown token; {HOW_TO_CREATE}"
        )));
    };
    if !bearer.matches(&digest) {
        return Err(Error::Unauthenticated(format!(
            "unknown token; {HOW_TO_CREATE}"
        )));
    }
    if record.revoked_at.is_some() {
        return Err(Error::Unauthenticated(format!(
            "token {} was revoked; {HOW_TO_CREATE}",
            record.id
        )));
    }
    if let Some(t) = record.expires_at
        && unix_now() >= t
    {
        return Err(Error::Unauthenticated(format!(
            "token {} expired at {t:.0} (Unix time); {HOW_TO_CREATE}",
            record.id
        )));
    }
    Ok(Principal::Token(record))
}

impl Service {
    /// The caller of a request carrying `authorization` (the raw header or metadata value).
    ///
    /// With authentication off every caller is [`Principal::Open`]. Otherwise a presented token
    /// is always verified (also on an open loopback server, so a mistake shows before it is
    /// deployed), and a missing one is refused once tokens are required.
    pub async fn authenticate(&self, authorization: Option<&str>) -> Result<Principal> {
        let auth = &self.auth;
        if auth.mode == AuthMode::Off {
            return Ok(Principal::Open);
        }
        match authorization {
            Some(value) => {
                let store = self.store.clone();
                let value = value.to_string();
                let p = blocking(move || verify(&store, &value)).await;
                if p.is_err() {
                    self.metrics.auth_failures.inc();
                }
                p
            }
            None => {
                if !auth.required.load(Ordering::Relaxed) && auth.due_for_token_check(unix_now()) {
                    let store = self.store.clone();
                    if blocking(move || store.has_tokens()).await? {
                        auth.required.store(true, Ordering::Relaxed);
                    }
                }
                if auth.required.load(Ordering::Relaxed) {
                    self.metrics.auth_failures.inc();
                    Err(Error::Unauthenticated(format!(
                        "this server requires a bearer token (gRPC metadata or HTTP header \
                         `authorization: Bearer <token>`); {HOW_TO_CREATE}"
                    )))
                } else {
                    Ok(Principal::Open)
                }
            }
        }
    }

    /// Creates a token (admins only); the bearer string is in the answer only.
    pub async fn create_token(&self, who: &Principal, t: NewToken) -> Result<IssuedToken> {
        who.check_admin("creating tokens")
            .map_err(|d| denied(d, "token", ""))?;
        self.check_open()?;
        let store = self.store.clone();
        let issued = blocking(move || issue_token(&store, t)).await?;
        if self.auth.mode == AuthMode::Auto {
            self.auth.required.store(true, Ordering::Relaxed);
        }
        tracing::info!(token = %issued.record.id, role = %issued.record.role, by = who.label(), "token created");
        Ok(issued)
    }

    /// Every token record (admins only).
    pub async fn list_tokens(&self, who: &Principal) -> Result<Vec<TokenRecord>> {
        who.check_admin("listing tokens")
            .map_err(|d| denied(d, "token", ""))?;
        let store = self.store.clone();
        blocking(move || store.tokens()).await
    }

    /// Revokes a token (admins only); it is refused from the next request on.
    pub async fn revoke_token(&self, who: &Principal, id: &str) -> Result<TokenRecord> {
        who.check_admin("revoking tokens")
            .map_err(|d| denied(d, "token", id))?;
        self.check_open()?;
        let store = self.store.clone();
        let key = id.to_string();
        let t = blocking(move || revoke_token(&store, &key)).await?;
        tracing::info!(token = %id, by = who.label(), "token revoked");
        self.auth.revocations.send_modify(|n| *n += 1);
        Ok(t)
    }

    /// Changes whenever a token is revoked through this server ([`Self::still_valid`] tells
    /// whose).
    pub fn revocations(&self) -> tokio::sync::watch::Receiver<u64> {
        self.auth.revocations()
    }

    /// Whether the token behind `who` is still active (not revoked, not expired; an open
    /// principal always is): open streams ask this when a revocation happens and every
    /// [`STREAM_TOKEN_CHECK_SECS`], and end with the error otherwise.
    pub async fn still_valid(&self, who: &Principal) -> Result<()> {
        let Principal::Token(t) = who else {
            return Ok(());
        };
        let store = self.store.clone();
        let id = t.id.clone();
        let record = blocking(move || store.token(&id)).await?;
        match record {
            Some((r, _)) if r.revoked_at.is_some() => Err(Error::Unauthenticated(format!(
                "token {} was revoked while this stream was open; {HOW_TO_CREATE}",
                r.id
            ))),
            Some((r, _)) if r.expires_at.is_some_and(|e| unix_now() >= e) => {
                Err(Error::Unauthenticated(format!(
                    "token {} expired while this stream was open; {HOW_TO_CREATE}",
                    r.id
                )))
            }
            Some(_) => Ok(()),
            None => Err(Error::Unauthenticated(format!(
                "token {} no longer exists; {HOW_TO_CREATE}",
                t.id
            ))),
        }
    }

    /// Checks `access` on `map` for `who`; a hidden map reads as `kind` `id` not found.
    pub(super) fn authorize(
        who: &Principal,
        map: &str,
        access: Access,
        kind: &'static str,
        id: &str,
    ) -> Result<()> {
        who.check(map, access).map_err(|d| denied(d, kind, id))
    }

    /// Server-wide reads such as a protected `/metrics`.
    pub fn authorize_server_read(&self, who: &Principal, what: &str) -> Result<()> {
        who.check_server_read(what)
            .map_err(|d| denied(d, "route", what))
    }
}
