//! `loopd token create|list|revoke|generate|import`: bearer tokens, on the data directory (offline, also while
//! the server runs: SQLite's WAL lets both write) or through a running server's admin API
//! (`--grpc URL` with an admin token).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context as _, bail};
use clap::{Args, Subcommand};
use loopd_proto::connect::{Bearer, ClientTls};
use loopd_proto::v1 as pb;
use serde_json::json;

use crate::api::grpc::admin::{role_out, token_in};
use crate::auth::{BearerToken, IssuedToken, NewToken, Role, TokenRecord};
use crate::config::{Config, Overrides};
use crate::store::{Store, unix_now};

/// `loopd token ...`.
#[derive(Subcommand)]
pub enum TokenCommand {
    /// Create a token and print it (shown only this once).
    Create(CreateArgs),
    /// List tokens (never their secrets).
    List(Where),
    /// Revoke a token by id: refused from the next request on.
    Revoke(RevokeArgs),
    /// Print a new random token value without storing it (for `import`, e.g. via a Secret).
    Generate,
    /// Store a token value made by `generate` (idempotent: importing the same value with the same
    /// name, role and maps again changes nothing). On the data directory only.
    Import(ImportArgs),
}

/// A data directory: given, or the configuration's.
#[derive(Args, Clone)]
pub struct DataDir {
    /// Server configuration file (for `data_dir`).
    #[arg(long, env = "LOOPD_CONFIG")]
    pub config: Option<PathBuf>,
    /// Data directory of the store (overrides the configuration's).
    #[arg(long, env = "LOOPD_DATA_DIR")]
    pub data_dir: Option<PathBuf>,
}

/// Which store: a data directory, or a running server.
#[derive(Args, Clone)]
pub struct Where {
    #[command(flatten)]
    pub dir: DataDir,
    /// Instead: a running server's gRPC URL (needs an admin --token).
    #[arg(long, conflicts_with_all = ["config", "data_dir"])]
    pub grpc: Option<String>,
    /// Admin token for --grpc.
    #[arg(long, env = "LOOPD_TOKEN", hide_env_values = true, requires = "grpc")]
    pub token: Option<String>,
    /// CA certificate (PEM) of an https:// --grpc server.
    #[arg(long, requires = "grpc")]
    pub ca_cert: Option<PathBuf>,
    /// Client certificate (PEM) for a mutual-TLS server.
    #[arg(long, requires = "client_key")]
    pub client_cert: Option<PathBuf>,
    /// Client key (PEM) for a mutual-TLS server.
    #[arg(long, requires = "client_cert")]
    pub client_key: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// What a token grants and what it is called.
#[derive(Args)]
pub struct Grant {
    /// admin (everything), robot (stream into and read its maps), viewer (read-only).
    #[arg(long, value_enum)]
    pub role: Role,
    /// A map the token is limited to (repeatable; required for robots).
    #[arg(long = "map")]
    pub maps: Vec<String>,
    /// A name for people (`robot-7`).
    #[arg(long)]
    pub name: String,
}

/// `loopd token create`.
#[derive(Args)]
pub struct CreateArgs {
    #[command(flatten)]
    pub grant: Grant,
    /// Lifetime, e.g. `30d`, `12h`, `90m` (default: no expiry).
    #[arg(long, value_parser = humantime::parse_duration)]
    pub expires_in: Option<Duration>,
    #[command(flatten)]
    pub at: Where,
}

/// `loopd token import`.
#[derive(Args)]
pub struct ImportArgs {
    /// File holding the token value (`loopd_<12 hex>_<64 hex>`, surrounding whitespace ignored);
    /// `-` reads standard input.
    #[arg(long)]
    pub file: PathBuf,
    #[command(flatten)]
    pub grant: Grant,
    #[command(flatten)]
    pub dir: DataDir,
}

/// `loopd token revoke`.
#[derive(Args)]
pub struct RevokeArgs {
    /// The token's id (12 hex digits, as `loopd token list` shows).
    pub id: String,
    #[command(flatten)]
    pub at: Where,
}

/// Runs a token subcommand.
pub fn run(cmd: TokenCommand) -> anyhow::Result<()> {
    match cmd {
        TokenCommand::Create(a) => {
            let t = NewToken {
                name: a.grant.name,
                role: a.grant.role,
                maps: a.grant.maps,
                expires_at: a.expires_in.map(|d| unix_now() + d.as_secs_f64()),
            };
            let issued = match &a.at.grpc {
                None => crate::service::issue_token(&open(&a.at.dir, true)?, t)?,
                Some(url) => remote(&a.at, url, |mut c| async move {
                    let r = c
                        .create_token(pb::CreateTokenRequest {
                            name: t.name,
                            role: role_out(t.role) as i32,
                            maps: t.maps,
                            expires_at: t.expires_at,
                        })
                        .await?
                        .into_inner();
                    Ok(IssuedToken {
                        record: token_in(r.token.context("the server sent no token")?)?,
                        token: r.bearer,
                    })
                })?,
            };
            if a.at.json {
                println!(
                    "{}",
                    json!({ "token": issued.token, "record": record_json(&issued.record) })
                );
            } else {
                eprintln!(
                    "created {} token {} ({}){}; it is shown only now, store it safely:",
                    issued.record.role,
                    issued.record.id,
                    issued.record.name,
                    scope(&issued.record)
                );
                println!("{}", issued.token);
            }
            Ok(())
        }
        TokenCommand::Generate => {
            println!("{}", BearerToken::generate().expose());
            Ok(())
        }
        TokenCommand::Import(a) => {
            let text = if a.file.as_os_str() == "-" {
                std::io::read_to_string(std::io::stdin()).context("reading standard input")?
            } else {
                std::fs::read_to_string(&a.file)
                    .with_context(|| format!("reading {}", a.file.display()))?
            };
            let bearer = BearerToken::parse(text.trim())
                .with_context(|| format!("the token in {}", a.file.display()))?;
            let t = NewToken {
                name: a.grant.name,
                role: a.grant.role,
                maps: a.grant.maps,
                expires_at: None,
            };
            let (record, new) = crate::service::import_token(&open(&a.dir, true)?, t, &bearer)?;
            eprintln!(
                "{} {} token {} ({}){}",
                if new { "imported" } else { "already stored:" },
                record.role,
                record.id,
                record.name,
                scope(&record)
            );
            Ok(())
        }
        TokenCommand::List(at) => {
            let tokens = match &at.grpc {
                None => open(&at.dir, false)?.tokens()?,
                Some(url) => remote(&at, url, |mut c| async move {
                    c.list_tokens(pb::ListTokensRequest {})
                        .await?
                        .into_inner()
                        .tokens
                        .into_iter()
                        .map(|t| token_in(t).map_err(anyhow::Error::from))
                        .collect()
                })?,
            };
            if at.json {
                println!(
                    "{}",
                    json!({ "tokens": tokens.iter().map(record_json).collect::<Vec<_>>() })
                );
            } else {
                let now = unix_now();
                println!(
                    "{:<12}  {:<6}  {:<8}  {:<20}  maps",
                    "id", "role", "state", "name"
                );
                for t in &tokens {
                    let state = if t.revoked_at.is_some() {
                        "revoked"
                    } else if !t.is_active(now) {
                        "expired"
                    } else {
                        "active"
                    };
                    let maps = if t.maps.is_empty() {
                        "(all)".to_string()
                    } else {
                        t.maps.join(",")
                    };
                    println!(
                        "{:<12}  {:<6}  {:<8}  {:<20}  {maps}",
                        t.id, t.role, state, t.name
                    );
                }
            }
            Ok(())
        }
        TokenCommand::Revoke(a) => {
            let t = match &a.at.grpc {
                None => crate::service::revoke_token(&open(&a.at.dir, false)?, &a.id)?,
                Some(url) => {
                    let id = a.id.clone();
                    remote(&a.at, url, |mut c| async move {
                        Ok(token_in(
                            c.revoke_token(pb::RevokeTokenRequest { id })
                                .await?
                                .into_inner(),
                        )?)
                    })?
                }
            };
            if a.at.json {
                println!("{}", record_json(&t));
            } else {
                eprintln!("revoked token {} ({})", t.id, t.name);
            }
            Ok(())
        }
    }
}

fn scope(t: &TokenRecord) -> String {
    if t.maps.is_empty() {
        String::new()
    } else {
        format!(" for maps {}", t.maps.join(", "))
    }
}

fn record_json(t: &TokenRecord) -> serde_json::Value {
    json!({
        "id": t.id, "name": t.name, "role": t.role.as_str(), "maps": t.maps,
        "created_at": t.created_at, "expires_at": t.expires_at, "revoked_at": t.revoked_at,
    })
}

/// The store of a data directory (`create`: a new one may be made).
pub(crate) fn open(at: &DataDir, create: bool) -> anyhow::Result<Store> {
    let config = Config::resolve(&Overrides {
        config: at.config.clone(),
        data_dir: at.data_dir.clone(),
        ..Overrides::default()
    })?;
    let dir = &config.server.data_dir;
    if !create && !dir.join(crate::store::DATABASE_FILE).exists() {
        bail!(
            "no loopd database in {}: pass the server's --data-dir (or --config), or --grpc URL",
            dir.display()
        );
    }
    Store::open(dir).with_context(|| format!("opening the store in {}", dir.display()))
}

type AdminClient = pb::admin_client::AdminClient<loopd_proto::connect::AuthedChannel>;

fn remote<T, F, Fut>(at: &Where, url: &str, f: F) -> anyhow::Result<T>
where
    F: FnOnce(AdminClient) -> Fut,
    Fut: std::future::Future<Output = anyhow::Result<T>>,
{
    let endpoint = tonic::transport::Endpoint::from_shared(url.to_string())
        .with_context(|| format!("invalid --grpc URL `{url}`"))?;
    let endpoint = ClientTls {
        ca_cert: at.ca_cert.clone(),
        client_cert: at.client_cert.clone(),
        client_key: at.client_key.clone(),
    }
    .apply(endpoint)
    .map_err(anyhow::Error::msg)?;
    let bearer = Bearer::new(at.token.as_deref()).map_err(anyhow::Error::msg)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let ch = endpoint
            .connect()
            .await
            .with_context(|| format!("cannot reach the loopd server at {url}"))?;
        f(pb::admin_client::AdminClient::with_interceptor(ch, bearer)).await
    })
}
