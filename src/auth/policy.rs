//! Who may do what: the caller of a request and the rule each operation applies.
//!
//! The rules, by role:
//!
//! | operation                                   | admin | robot (its maps) | viewer (its maps) |
//! |---------------------------------------------|-------|------------------|-------------------|
//! | read sessions, keyframes, loops, maps       | yes   | yes              | yes               |
//! | create a session, stream keyframes, poses   | yes   | yes              | no                |
//! | query places                                | yes   | yes              | no                |
//! | delete a session                            | yes   | no               | no                |
//! | manage tokens, read `/metrics` (protected)  | yes   | no               | unscoped only (metrics) |
//!
//! A map outside a token's scope does not exist for it: asking for one of its sessions answers
//! "not found" exactly as for an id that was never created, so neither ids, names nor counts of
//! other maps leak. An operation on a visible map that the role may not do answers "permission
//! denied".

use super::token::{Role, TokenRecord};

/// What an operation does to a map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Reads what is stored.
    Read,
    /// Creates sessions, stores keyframes or poses.
    Write,
    /// Runs the networks on a query image (place recognition, verification).
    Query,
    /// Deletes stored data.
    Delete,
}

impl Access {
    fn verb(self) -> &'static str {
        match self {
            Access::Read => "read",
            Access::Write => "write to",
            Access::Query => "query places in",
            Access::Delete => "delete from",
        }
    }
}

/// The caller of a request.
#[derive(Debug, Clone, PartialEq)]
pub enum Principal {
    /// Authentication is off (a loopback server without tokens): everything is allowed.
    Open,
    /// A verified, active token.
    Token(TokenRecord),
}

/// Why an operation is refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Denial {
    /// The map is outside the token's scope: answer as if it did not exist.
    Hidden,
    /// The map is visible but the role may not do this; the message says what it may do.
    Forbidden(String),
}

impl Principal {
    /// The token's role; `Open` acts as an admin.
    pub fn role(&self) -> Role {
        match self {
            Principal::Open => Role::Admin,
            Principal::Token(t) => t.role,
        }
    }

    /// The token id for logs and limits (`open` without authentication).
    pub fn label(&self) -> &str {
        match self {
            Principal::Open => "open",
            Principal::Token(t) => &t.id,
        }
    }

    /// Whether `map` exists for this caller.
    pub fn sees_map(&self, map: &str) -> bool {
        match self {
            Principal::Open => true,
            Principal::Token(t) => {
                t.role == Role::Admin || t.maps.is_empty() || t.maps.iter().any(|m| m == map)
            }
        }
    }

    /// Whether every map exists for this caller (listings need no filter).
    pub fn sees_every_map(&self) -> bool {
        match self {
            Principal::Open => true,
            Principal::Token(t) => t.role == Role::Admin || t.maps.is_empty(),
        }
    }

    /// May this caller do `access` on `map`?
    pub fn check(&self, map: &str, access: Access) -> Result<(), Denial> {
        if !self.sees_map(map) {
            return Err(Denial::Hidden);
        }
        let allowed = matches!(
            (self.role(), access),
            (Role::Admin, _)
                | (Role::Robot, Access::Read | Access::Write | Access::Query)
                | (Role::Viewer, Access::Read)
        );
        if allowed {
            Ok(())
        } else {
            Err(Denial::Forbidden(format!(
                "a {} token may not {} map `{map}`{}",
                self.role(),
                access.verb(),
                match self.role() {
                    Role::Viewer => "; viewer tokens are read-only",
                    Role::Robot => "; deleting needs an admin token",
                    Role::Admin => "",
                }
            )))
        }
    }

    /// Token management and other server-wide administration.
    pub fn check_admin(&self, what: &str) -> Result<(), Denial> {
        if self.role() == Role::Admin {
            Ok(())
        } else {
            Err(Denial::Forbidden(format!(
                "{what} needs an admin token; this is a {} token",
                self.role()
            )))
        }
    }

    /// Server-wide reads (`/metrics` when protected): admins and unscoped viewers.
    pub fn check_server_read(&self, what: &str) -> Result<(), Denial> {
        match self.role() {
            Role::Admin => Ok(()),
            Role::Viewer if self.sees_every_map() => Ok(()),
            r => Err(Denial::Forbidden(format!(
                "{what} needs an admin or an unscoped viewer token; this is a {r} token{}",
                if r == Role::Viewer {
                    " limited to some maps"
                } else {
                    ""
                }
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn token(role: Role, maps: &[&str]) -> Principal {
        Principal::Token(TokenRecord {
            id: "0".repeat(12),
            name: "t".into(),
            role,
            maps: maps.iter().map(|m| m.to_string()).collect(),
            created_at: 0.0,
            expires_at: None,
            revoked_at: None,
        })
    }

    /// The table in the module documentation, cell by cell.
    #[test]
    fn the_rules_follow_the_documented_table() {
        use Access::*;
        let admin = token(Role::Admin, &[]);
        let robot = token(Role::Robot, &["lab"]);
        let viewer = token(Role::Viewer, &["lab"]);
        let any_viewer = token(Role::Viewer, &[]);
        for a in [Read, Write, Query, Delete] {
            assert!(admin.check("lab", a).is_ok());
            assert!(Principal::Open.check("lab", a).is_ok());
            assert_eq!(robot.check("yard", a), Err(Denial::Hidden));
            assert_eq!(viewer.check("yard", a), Err(Denial::Hidden));
        }
        assert!(robot.check("lab", Read).is_ok());
        assert!(robot.check("lab", Write).is_ok());
        assert!(robot.check("lab", Query).is_ok());
        assert!(matches!(
            robot.check("lab", Delete),
            Err(Denial::Forbidden(_))
        ));
        assert!(viewer.check("lab", Read).is_ok());
        assert!(any_viewer.check("yard", Read).is_ok());
        for a in [Write, Query, Delete] {
            assert!(matches!(viewer.check("lab", a), Err(Denial::Forbidden(_))));
            assert!(matches!(
                any_viewer.check("yard", a),
                Err(Denial::Forbidden(_))
            ));
        }
        assert!(admin.check_admin("x").is_ok());
        assert!(robot.check_admin("x").is_err());
        assert!(any_viewer.check_server_read("x").is_ok());
        assert!(viewer.check_server_read("x").is_err());
        assert!(robot.check_server_read("x").is_err());
    }
}
