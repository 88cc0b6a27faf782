//! Tenants and their API keys. A key is 32 random bytes shown once; only its SHA-256 is stored.

use sqlx::FromRow;

use super::{Store, TenantId, new_id, random_hex, sha256_hex};
use crate::error::{Error, Result};

/// A tenant: the unit of isolation and of quotas.
#[derive(Debug, Clone, PartialEq, Eq, FromRow)]
pub struct Tenant {
    /// Tenant id.
    pub id: TenantId,
    /// Unique name.
    pub name: String,
    /// Quota: experiments running at once.
    pub max_running: i64,
    /// Quota: experiments waiting in the queue.
    pub max_queued: i64,
    /// Creation time, ms.
    pub created_at: i64,
}

/// A freshly created API key; `key` exists only in this value.
#[derive(Debug, Clone)]
pub struct ApiKey {
    /// The tenant it authenticates.
    pub tenant: Tenant,
    /// The key itself, `coal_…`; not stored anywhere.
    pub key: String,
}

/// Quotas of a new tenant.
#[derive(Debug, Clone, Copy)]
pub struct Quotas {
    /// Experiments running at once.
    pub max_running: i64,
    /// Experiments waiting in the queue.
    pub max_queued: i64,
}

impl Default for Quotas {
    fn default() -> Self {
        Self {
            max_running: 2,
            max_queued: 20,
        }
    }
}

/// A new API key for tenant `tenant_id`, stored as its SHA-256 (and its first 13 characters,
/// to tell keys apart); the key itself is returned once.
async fn insert_key(
    conn: &mut sqlx::AnyConnection,
    tenant_id: &TenantId,
    now: i64,
) -> Result<String> {
    let key = format!("coal_{}", random_hex(32));
    sqlx::query(
        "INSERT INTO api_keys (key_hash, tenant_id, prefix, created_at) VALUES ($1, $2, $3, $4)",
    )
    .bind(sha256_hex(key.as_bytes()))
    .bind(tenant_id)
    .bind(&key[..13])
    .bind(now)
    .execute(conn)
    .await?;
    Ok(key)
}

impl Store {
    /// Creates a tenant and its first API key.
    pub async fn create_tenant(&self, name: &str, quotas: Quotas) -> Result<ApiKey> {
        crate::error::check_chars("name", name, 64)?;
        let now = self.now_ms();
        let id = new_id("ten");
        let mut tx = self.writer.begin().await?;
        let res = sqlx::query(
            "INSERT INTO tenants (id, name, max_running, max_queued, created_at) VALUES ($1, $2, $3, $4, $5)",
        )
        .bind(&id)
        .bind(name)
        .bind(quotas.max_running)
        .bind(quotas.max_queued)
        .bind(now)
        .execute(&mut *tx)
        .await;
        if let Err(sqlx::Error::Database(e)) = &res
            && e.is_unique_violation()
        {
            return Err(Error::FailedPrecondition(format!(
                "a tenant named `{name}` already exists"
            )));
        }
        res?;
        let id = TenantId::from(id);
        let key = insert_key(&mut tx, &id, now).await?;
        tx.commit().await?;
        let tenant = Tenant {
            id,
            name: name.to_string(),
            max_running: quotas.max_running,
            max_queued: quotas.max_queued,
            created_at: now,
        };
        Ok(ApiKey { tenant, key })
    }

    /// A further API key for an existing tenant (shown once, stored hashed).
    pub async fn create_api_key(&self, tenant: &Tenant) -> Result<ApiKey> {
        let mut conn = self.writer.acquire().await?;
        let key = insert_key(&mut conn, &tenant.id, self.now_ms()).await?;
        Ok(ApiKey {
            tenant: tenant.clone(),
            key,
        })
    }

    /// Revokes every live API key of the tenant named `name` (it is locked out until a
    /// [`rotate_key`](Self::rotate_key)); returns the tenant and how many keys were revoked.
    /// Takes effect on the next call: keys are checked against the store on every request.
    pub async fn revoke_keys(&self, name: &str) -> Result<(Tenant, u64)> {
        let tenant = self.tenant_by_name(name).await?;
        let n = sqlx::query(
            "UPDATE api_keys SET revoked_at = $1 WHERE tenant_id = $2 AND revoked_at IS NULL",
        )
        .bind(self.now_ms())
        .bind(&tenant.id)
        .execute(&self.writer)
        .await?
        .rows_affected();
        Ok((tenant, n))
    }

    /// A new API key for the tenant named `name`, every earlier key revoked in the same
    /// transaction (a leaked key stops working the moment its replacement exists); returns
    /// the new key and how many were revoked.
    pub async fn rotate_key(&self, name: &str) -> Result<(ApiKey, u64)> {
        let tenant = self.tenant_by_name(name).await?;
        let now = self.now_ms();
        let mut tx = self.writer.begin().await?;
        let revoked = sqlx::query(
            "UPDATE api_keys SET revoked_at = $1 WHERE tenant_id = $2 AND revoked_at IS NULL",
        )
        .bind(now)
        .bind(&tenant.id)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        let key = insert_key(&mut tx, &tenant.id, now).await?;
        tx.commit().await?;
        Ok((ApiKey { tenant, key }, revoked))
    }

    /// The tenant a key belongs to; `Unauthenticated` for an unknown or revoked key.
    pub async fn authenticate(&self, key: &str) -> Result<Tenant> {
        let hash = sha256_hex(key.as_bytes());
        sqlx::query_as::<_, Tenant>(
            "SELECT t.id, t.name, t.max_running, t.max_queued, t.created_at
             FROM api_keys k JOIN tenants t ON t.id = k.tenant_id
             WHERE k.key_hash = $1 AND k.revoked_at IS NULL",
        )
        .bind(hash)
        .fetch_optional(&self.pool)
        .await?
        .ok_or_else(unknown_key)
    }

    /// A tenant by name.
    pub async fn tenant_by_name(&self, name: &str) -> Result<Tenant> {
        sqlx::query_as::<_, Tenant>(
            "SELECT id, name, max_running, max_queued, created_at FROM tenants WHERE name = $1",
        )
        .bind(name)
        .fetch_optional(&self.pool)
        .await?
        .ok_or_else(|| Error::NotFound(format!("tenant `{name}`")))
    }
}

/// What an API key that matches no live key gets (authentication's one answer, whichever
/// statement looked it up).
pub(crate) fn unknown_key() -> Error {
    Error::Unauthenticated("unknown or revoked API key".into())
}
