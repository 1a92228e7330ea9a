//! The `tokens` table (token records with the SHA-256 of their secrets) and the readiness
//! probe's `health` row.

use rusqlite::{OptionalExtension, Row, params};

use super::Store;
use crate::auth::{Role, TokenRecord};
use crate::error::{Error, Result};

const COLUMNS: &str = "id, name, role, maps, created_at, expires_at, revoked_at, secret_sha256";

fn record(r: &Row<'_>) -> rusqlite::Result<(TokenRecord, Vec<u8>)> {
    let role: String = r.get(2)?;
    let maps: String = r.get(3)?;
    let bad = |what: &str, v: &str| {
        rusqlite::Error::FromSqlConversionFailure(
            0,
            rusqlite::types::Type::Text,
            format!("stored token has an unreadable {what}: {v}").into(),
        )
    };
    Ok((
        TokenRecord {
            id: r.get(0)?,
            name: r.get(1)?,
            role: role.parse::<Role>().map_err(|_| bad("role", &role))?,
            maps: serde_json::from_str(&maps).map_err(|_| bad("map list", &maps))?,
            created_at: r.get(4)?,
            expires_at: r.get(5)?,
            revoked_at: r.get(6)?,
        },
        r.get(7)?,
    ))
}

impl Store {
    /// Commits one tiny write (the readiness probe): fails when the disk is full, the file is
    /// read-only or another process holds the write lock past the busy timeout.
    pub fn probe_write(&self, now: f64) -> Result<()> {
        self.write(|c| {
            c.execute(
                "INSERT INTO health(id, probed_at) VALUES (1, ?1)
                 ON CONFLICT(id) DO UPDATE SET probed_at = excluded.probed_at",
                [now],
            )?;
            Ok(())
        })
    }

    /// Stores a new token record with the digest of its secret.
    pub fn insert_token(&self, t: &TokenRecord, secret_sha256: &[u8; 32]) -> Result<()> {
        let maps = serde_json::to_string(&t.maps).map_err(|e| Error::Internal(e.to_string()))?;
        self.write(|c| {
            c.execute(
                "INSERT INTO tokens(id, name, role, maps, secret_sha256, created_at, expires_at, revoked_at)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
                params![
                    t.id,
                    t.name,
                    t.role.as_str(),
                    maps,
                    &secret_sha256[..],
                    t.created_at,
                    t.expires_at,
                    t.revoked_at
                ],
            )?;
            Ok(())
        })
    }

    /// A token record and its secret's digest.
    pub fn token(&self, id: &str) -> Result<Option<(TokenRecord, Vec<u8>)>> {
        self.read(|c| {
            Ok(c.query_row(
                &format!("SELECT {COLUMNS} FROM tokens WHERE id = ?1"),
                [id],
                record,
            )
            .optional()?)
        })
    }

    /// Every token record, oldest first.
    pub fn tokens(&self) -> Result<Vec<TokenRecord>> {
        self.read(|c| {
            let mut st = c.prepare(&format!(
                "SELECT {COLUMNS} FROM tokens ORDER BY created_at, id"
            ))?;
            let rows = st.query_map([], record)?;
            Ok(rows
                .map(|r| r.map(|(t, _)| t))
                .collect::<rusqlite::Result<_>>()?)
        })
    }

    /// Whether any token was ever created (revoked ones count).
    pub fn has_tokens(&self) -> Result<bool> {
        self.read(|c| Ok(c.query_row("SELECT EXISTS(SELECT 1 FROM tokens)", [], |r| r.get(0))?))
    }

    /// Marks a token revoked at `now`; `None` if there is no such token, `Some(false)` if it
    /// was already revoked.
    pub fn revoke_token(&self, id: &str, now: f64) -> Result<Option<bool>> {
        self.write(|c| {
            let tx = c.transaction()?;
            let revoked: Option<Option<f64>> = tx
                .query_row("SELECT revoked_at FROM tokens WHERE id = ?1", [id], |r| {
                    r.get(0)
                })
                .optional()?;
            let out = match revoked {
                None => None,
                Some(Some(_)) => Some(false),
                Some(None) => {
                    tx.execute(
                        "UPDATE tokens SET revoked_at = ?2 WHERE id = ?1",
                        params![id, now],
                    )?;
                    Some(true)
                }
            };
            tx.commit()?;
            Ok(out)
        })
    }
}
