//! Identifiers that store and queue calls take beside an experiment id: a tenant id and a
//! lease token are their own types, so that `experiment(tenant, id)` or
//! `finish(id, token, …)` cannot be called with two strings swapped.

use std::fmt;

/// A tenant's id (`ten_…`).
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, sqlx::Type, serde::Serialize)]
#[sqlx(transparent)]
#[serde(transparent)]
pub struct TenantId(String);

/// The token of one lease of a running experiment, which every worker write must present.
#[derive(Clone, Debug, PartialEq, Eq, sqlx::Type)]
#[sqlx(transparent)]
pub struct LeaseToken(String);

macro_rules! string_id {
    ($t:ident) => {
        impl $t {
            /// The id as the string it is stored and sent as.
            pub fn as_str(&self) -> &str {
                &self.0
            }
        }

        impl From<String> for $t {
            fn from(s: String) -> Self {
                Self(s)
            }
        }

        impl From<&str> for $t {
            fn from(s: &str) -> Self {
                Self(s.to_string())
            }
        }

        impl From<$t> for String {
            fn from(id: $t) -> Self {
                id.0
            }
        }

        impl fmt::Display for $t {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(&self.0)
            }
        }
    };
}

string_id!(TenantId);
string_id!(LeaseToken);
