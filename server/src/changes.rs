//! Changes of experiments between the servers of one PostgreSQL database: each server
//! publishes the ids it changes (`NOTIFY coalition_changes`) and wakes its own watchers for the
//! ids the others publish (`LISTEN`), so a Watch stream on one server follows a job whose worker
//! reports to another. On SQLite (one server) nothing leaves the process.

use std::sync::Arc;
use std::time::Duration;

use sqlx::postgres::PgListener;
use tokio::sync::watch;

use crate::state::AppState;
use crate::store::{Backend, random_hex};
use crate::supervisor::stopped;

/// The notification channel.
const CHANNEL: &str = "coalition_changes";

/// This server's side of the feed.
#[derive(Debug)]
pub struct ChangeFeed {
    /// Tags this server's notifications, so that it does not wake its watchers twice.
    origin: String,
}

impl Default for ChangeFeed {
    fn default() -> Self {
        Self {
            origin: format!("srv_{}", random_hex(6)),
        }
    }
}

impl ChangeFeed {
    /// Tells the other servers that experiment `id` changed (PostgreSQL only; best effort: a
    /// lost notification delays a remote watcher until the experiment's next change).
    pub fn publish(&self, state: &AppState, id: &str) {
        if state.store.backend() != Backend::Postgres {
            return;
        }
        let pool = state.store.writer().clone();
        let payload = format!("{} {id}", self.origin);
        tokio::spawn(async move {
            if let Err(e) = sqlx::query("SELECT pg_notify($1, $2)")
                .bind(CHANNEL)
                .bind(payload)
                .execute(&pool)
                .await
            {
                tracing::debug!(error = %e, "change notification not sent");
            }
        });
    }

    /// The experiment a notification names, unless this server sent it.
    fn remote_change<'a>(&self, payload: &'a str) -> Option<&'a str> {
        let (origin, id) = payload.split_once(' ')?;
        (origin != self.origin).then_some(id)
    }
}

/// Wakes this server's watchers for the other servers' changes until `stop` (PostgreSQL only).
/// After the listening connection is lost, every watcher is woken once: notifications sent
/// meanwhile are gone, so each stream looks again.
pub async fn listen(state: Arc<AppState>, mut stop: watch::Receiver<bool>) {
    let Some(url) = state.store.database_url().map(str::to_string) else {
        return;
    };
    loop {
        let connected = async {
            let mut l = PgListener::connect(&url).await?;
            l.listen(CHANNEL).await?;
            Ok::<_, sqlx::Error>(l)
        };
        let mut listener = match connected.await {
            Ok(l) => l,
            Err(e) => {
                tracing::warn!(error = %e, "change listener cannot LISTEN; retrying");
                tokio::select! {
                    _ = tokio::time::sleep(Duration::from_secs(1)) => continue,
                    _ = stopped(&mut stop) => return,
                }
            }
        };
        state.watchers.notify_all();
        loop {
            tokio::select! {
                n = listener.try_recv() => match n {
                    Ok(Some(n)) => {
                        if let Some(id) = state.feed.remote_change(n.payload()) {
                            state.watchers.notify(id);
                        }
                    }
                    // The connection was lost; the next call reconnects and listens again.
                    Ok(None) => state.watchers.notify_all(),
                    Err(e) => {
                        tracing::warn!(error = %e, "change listener failed; reconnecting");
                        break;
                    }
                },
                _ = stopped(&mut stop) => return,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_server_skips_its_own_notifications_and_reads_the_others() {
        let a = ChangeFeed::default();
        let b = ChangeFeed::default();
        let sent_by_a = format!("{} exp_1", a.origin);
        assert_eq!(a.remote_change(&sent_by_a), None);
        assert_eq!(b.remote_change(&sent_by_a), Some("exp_1"));
        assert_eq!(b.remote_change("garbage"), None);
    }
}
