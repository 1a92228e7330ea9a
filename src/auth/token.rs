//! Bearer tokens: their wire form, their stored record, and how a presented secret is checked.
//!
//! A token reads `loopd_<id>_<secret>`: `id` is 12 hex digits (public, the key of the stored
//! record and what `loopd token list` shows), `secret` 64 hex digits (256 random bits). Only
//! SHA-256 of the secret is stored; the whole token is shown once, when it is created. A secret of
//! 256 random bits needs no slow password hash: the digest is preimage-resistant and compared in
//! constant time.

use std::fmt;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;

/// Prefix of every token, so a leaked one is recognisable (secret scanners, logs).
pub const TOKEN_PREFIX: &str = "loopd_";
const ID_HEX: usize = 12;
const SECRET_HEX: usize = 64;

/// What a token may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Everything, in every map, including token management.
    Admin,
    /// Create sessions in its maps, stream keyframes into them, query places in them, read them.
    Robot,
    /// Read-only, in its maps (all maps when it names none).
    Viewer,
}

crate::domain::named_set!(Role, "role", {
    Admin => "admin",
    Robot => "robot",
    Viewer => "viewer",
});

/// A stored token, without its secret.
#[derive(Debug, Clone, PartialEq)]
pub struct TokenRecord {
    /// Public id (12 hex digits).
    pub id: String,
    /// A name for people (`robot-7`, `grafana`).
    pub name: String,
    /// What it may do.
    pub role: Role,
    /// The maps it is limited to; empty: every map (admin, or an unscoped viewer).
    pub maps: Vec<String>,
    /// Creation time, seconds since the Unix epoch.
    pub created_at: f64,
    /// Expiry, seconds since the Unix epoch; `None`: never.
    pub expires_at: Option<f64>,
    /// Revocation time, seconds since the Unix epoch; `None`: valid.
    pub revoked_at: Option<f64>,
}

impl TokenRecord {
    /// Whether the token is usable at `now` (not revoked, not expired).
    pub fn is_active(&self, now: f64) -> bool {
        self.revoked_at.is_none() && self.expires_at.is_none_or(|t| now < t)
    }
}

/// A token to create.
#[derive(Debug, Clone, PartialEq)]
pub struct NewToken {
    /// A name for people.
    pub name: String,
    /// What it may do.
    pub role: Role,
    /// The maps it is limited to (required for robots; empty for admins).
    pub maps: Vec<String>,
    /// Expiry, seconds since the Unix epoch.
    pub expires_at: Option<f64>,
}

/// A freshly created token: its record and the bearer string, shown this once.
#[derive(Debug, Clone)]
pub struct IssuedToken {
    /// The stored record.
    pub record: TokenRecord,
    /// `loopd_<id>_<secret>`.
    pub token: String,
}

/// Why a bearer string is not a token at all.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MalformedToken {
    /// The header has no `Bearer ` scheme.
    #[error("the authorization value must read `Bearer <token>`")]
    Scheme,
    /// The token does not have the `loopd_<12 hex>_<64 hex>` form.
    #[error("malformed token: expected loopd_<12 hex digits>_<64 hex digits>")]
    Form,
}

/// A token split into its id and secret (not yet checked against the store).
#[derive(Clone, PartialEq, Eq)]
pub struct BearerToken {
    /// Public id.
    pub id: String,
    secret: String,
}

impl fmt::Debug for BearerToken {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "BearerToken({}, <secret>)", self.id)
    }
}

fn is_lower_hex(s: &str, len: usize) -> bool {
    s.len() == len
        && s.bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

impl BearerToken {
    /// Parses an `authorization` value: `Bearer <token>` (the scheme is case-insensitive).
    pub fn from_header(value: &str) -> Result<Self, MalformedToken> {
        let value = value.trim();
        let (scheme, rest) = value.split_once(' ').ok_or(MalformedToken::Scheme)?;
        if !scheme.eq_ignore_ascii_case("bearer") {
            return Err(MalformedToken::Scheme);
        }
        Self::parse(rest.trim())
    }

    /// Parses `loopd_<id>_<secret>`.
    pub fn parse(token: &str) -> Result<Self, MalformedToken> {
        let rest = token
            .strip_prefix(TOKEN_PREFIX)
            .ok_or(MalformedToken::Form)?;
        let (id, secret) = rest.split_once('_').ok_or(MalformedToken::Form)?;
        if !is_lower_hex(id, ID_HEX) || !is_lower_hex(secret, SECRET_HEX) {
            return Err(MalformedToken::Form);
        }
        Ok(BearerToken {
            id: id.to_string(),
            secret: secret.to_string(),
        })
    }

    /// A new random token, from rand's thread generator (ChaCha12, a CSPRNG seeded and
    /// periodically reseeded from the operating system).
    pub fn generate() -> Self {
        use rand::RngCore;
        let mut id = [0u8; ID_HEX / 2];
        let mut secret = [0u8; SECRET_HEX / 2];
        let mut rng = rand::rng();
        rng.fill_bytes(&mut id);
        rng.fill_bytes(&mut secret);
        BearerToken {
            id: hex::encode(id),
            secret: hex::encode(secret),
        }
    }

    /// The bearer string.
    pub fn expose(&self) -> String {
        format!("{TOKEN_PREFIX}{}_{}", self.id, self.secret)
    }

    /// SHA-256 of the secret, as stored.
    pub fn secret_digest(&self) -> [u8; 32] {
        Sha256::digest(self.secret.as_bytes()).into()
    }

    /// Whether the secret hashes to `stored` (compared in constant time).
    pub fn matches(&self, stored: &[u8]) -> bool {
        stored.len() == 32 && bool::from(self.secret_digest().ct_eq(stored))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_generated_token_parses_back_and_matches_only_its_own_digest() {
        let t = BearerToken::generate();
        let s = t.expose();
        assert!(s.starts_with("loopd_"));
        let back = BearerToken::from_header(&format!("Bearer {s}")).unwrap();
        assert_eq!(back, t);
        assert!(BearerToken::from_header(&format!("bearer  {s} ")).is_ok());
        assert!(back.matches(&t.secret_digest()));
        let other = BearerToken::generate();
        assert!(!back.matches(&other.secret_digest()));
        assert!(!back.matches(&t.secret_digest()[..31]));
    }

    #[test]
    fn malformed_values_are_named() {
        let t = BearerToken::generate().expose();
        assert_eq!(BearerToken::from_header(&t), Err(MalformedToken::Scheme));
        assert_eq!(
            BearerToken::from_header(&format!("Basic {t}")),
            Err(MalformedToken::Scheme)
        );
        for bad in [
            "loopd_",
            "loopd_abc_def",
            &t[..t.len() - 1],
            &format!("{t}0"),
            &t.to_uppercase(),
            &t.replace("loopd_", "lopd_"),
        ] {
            assert_eq!(
                BearerToken::from_header(&format!("Bearer {bad}")),
                Err(MalformedToken::Form),
                "{bad}"
            );
        }
    }

    #[test]
    fn activity_follows_revocation_and_expiry() {
        let mut r = TokenRecord {
            id: "0".repeat(12),
            name: "x".into(),
            role: Role::Viewer,
            maps: vec![],
            created_at: 0.0,
            expires_at: Some(10.0),
            revoked_at: None,
        };
        assert!(r.is_active(9.9));
        assert!(!r.is_active(10.0));
        r.expires_at = None;
        assert!(r.is_active(1e12));
        r.revoked_at = Some(5.0);
        assert!(!r.is_active(1.0));
    }
}
