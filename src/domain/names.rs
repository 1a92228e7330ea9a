//! Closed sets named by text (in the database, the configuration and on the wire): each has
//! `ALL`, `as_str`, `Display` and a `FromStr` whose error names the choices.

/// A name that is not one of a closed set's (a stored or configured value).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown {what} `{found}`: use one of {}", .choices.join(", "))]
pub struct UnknownName {
    /// What the name is of (`loop status`, `backend`).
    pub what: &'static str,
    /// The name found.
    pub found: String,
    /// The names that exist.
    pub choices: Vec<&'static str>,
}

impl UnknownName {
    /// An unknown `found` among `choices`.
    pub fn new<const N: usize>(
        what: &'static str,
        found: &str,
        choices: [&'static str; N],
    ) -> Self {
        Self {
            what,
            found: found.to_string(),
            choices: choices.to_vec(),
        }
    }
}

/// Implements `ALL`, `as_str`, `Display` and `FromStr` (failing with [`UnknownName`]) for an enum
/// whose variants are named `$name` as text.
macro_rules! named_set {
    ($t:ident, $what:literal, { $($v:ident => $name:literal),+ $(,)? }) => {
        impl $t {
            /// Every value, in declaration order.
            pub const ALL: [$t; [$($name),+].len()] = [$($t::$v),+];

            /// The value's name as text.
            pub fn as_str(&self) -> &'static str {
                match self {
                    $($t::$v => $name),+
                }
            }
        }

        impl std::fmt::Display for $t {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl std::str::FromStr for $t {
            type Err = $crate::domain::UnknownName;

            fn from_str(s: &str) -> Result<Self, Self::Err> {
                Self::ALL.into_iter().find(|v| v.as_str() == s).ok_or_else(|| {
                    $crate::domain::UnknownName::new($what, s, Self::ALL.map(|v| v.as_str()))
                })
            }
        }
    };
}

pub(crate) use named_set;
