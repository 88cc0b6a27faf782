//! Request counters and latency histograms for Prometheus `/metrics`, shared by the gRPC and
//! REST layers, plus the worker roll-call the dashboard and `/metrics` show.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Upper bounds of the latency buckets, seconds.
const BUCKETS: [f64; 12] = [
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 5.0,
];

#[derive(Debug, Default, Clone)]
struct Histogram {
    counts: [u64; BUCKETS.len()],
    count: u64,
    sum: f64,
}

/// Counters of one process.
#[derive(Debug, Default)]
pub struct Telemetry {
    requests: Mutex<BTreeMap<(String, String, String), Histogram>>,
    workers: Mutex<HashMap<String, Instant>>,
    /// Roll-call size at which the next sweep of stale ids runs.
    prune_at: std::sync::atomic::AtomicUsize,
}

/// A worker id not heard from for this long is forgotten (workers call in every lease/4).
pub const FORGET_WORKER_AFTER: Duration = Duration::from_secs(600);

impl Telemetry {
    /// Records one request of `api` (`grpc`/`http`) to `route` that ended with `code`.
    pub fn observe(&self, api: &str, route: &str, code: &str, elapsed: Duration) {
        let s = elapsed.as_secs_f64();
        let mut m = self.requests.lock().unwrap_or_else(|e| e.into_inner());
        let h = m
            .entry((api.to_string(), route.to_string(), code.to_string()))
            .or_default();
        h.count += 1;
        h.sum += s;
        for (i, b) in BUCKETS.iter().enumerate() {
            if s <= *b {
                h.counts[i] += 1;
            }
        }
    }

    /// Notes that `worker_id` called in.
    pub fn worker_seen(&self, worker_id: &str) {
        self.worker_seen_at(worker_id, Instant::now());
    }

    /// [`Telemetry::worker_seen`] at a given time (tests). Ids not heard from for
    /// [`FORGET_WORKER_AFTER`] are dropped, so made-up or long-gone worker ids neither stay in
    /// the roll-call nor grow it for ever.
    pub fn worker_seen_at(&self, worker_id: &str, at: Instant) {
        let mut w = self.workers.lock().unwrap_or_else(|e| e.into_inner());
        w.insert(worker_id.to_string(), at);
        // Amortised: a sweep only when the map has doubled since the last one.
        if w.len() >= self.prune_at.load(std::sync::atomic::Ordering::Relaxed) {
            w.retain(|_, t| t.elapsed() <= FORGET_WORKER_AFTER);
            self.prune_at
                .store((2 * w.len()).max(64), std::sync::atomic::Ordering::Relaxed);
        }
    }

    /// Worker ids currently remembered.
    pub fn known_workers(&self) -> usize {
        self.workers.lock().unwrap_or_else(|e| e.into_inner()).len()
    }

    /// Workers heard from within `window`.
    pub fn live_workers(&self, window: Duration) -> usize {
        let w = self.workers.lock().unwrap_or_else(|e| e.into_inner());
        w.values().filter(|t| t.elapsed() <= window).count()
    }

    /// The Prometheus text exposition of the request metrics.
    pub fn render_requests(&self, out: &mut String) {
        let m = self.requests.lock().unwrap_or_else(|e| e.into_inner());
        out.push_str(
            "# HELP coalition_requests_total Requests served, by API, route and status.\n",
        );
        out.push_str("# TYPE coalition_requests_total counter\n");
        for ((api, route, code), h) in m.iter() {
            let _ = writeln!(
                out,
                "coalition_requests_total{{api=\"{api}\",route=\"{route}\",code=\"{code}\"}} {}",
                h.count
            );
        }
        out.push_str("# HELP coalition_request_duration_seconds Request latency.\n");
        out.push_str("# TYPE coalition_request_duration_seconds histogram\n");
        let mut merged: BTreeMap<(String, String), Histogram> = BTreeMap::new();
        for ((api, route, _), h) in m.iter() {
            let e = merged.entry((api.clone(), route.clone())).or_default();
            e.count += h.count;
            e.sum += h.sum;
            for i in 0..BUCKETS.len() {
                e.counts[i] += h.counts[i];
            }
        }
        for ((api, route), h) in merged {
            let l = format!("api=\"{api}\",route=\"{route}\"");
            for (i, b) in BUCKETS.iter().enumerate() {
                let _ = writeln!(
                    out,
                    "coalition_request_duration_seconds_bucket{{{l},le=\"{b}\"}} {}",
                    h.counts[i]
                );
            }
            let _ = writeln!(
                out,
                "coalition_request_duration_seconds_bucket{{{l},le=\"+Inf\"}} {}",
                h.count
            );
            let _ = writeln!(
                out,
                "coalition_request_duration_seconds_sum{{{l}}} {}",
                h.sum
            );
            let _ = writeln!(
                out,
                "coalition_request_duration_seconds_count{{{l}}} {}",
                h.count
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 13 (9): 2,000 made-up worker ids stayed in the roll-call for ever.
    #[test]
    fn stale_worker_ids_are_forgotten() {
        let t = Telemetry::default();
        let long_ago = Instant::now()
            .checked_sub(FORGET_WORKER_AFTER + Duration::from_secs(1))
            .expect("the clock is past the forget interval");
        for i in 0..2000 {
            t.worker_seen_at(&format!("fake-{i}"), long_ago);
        }
        for i in 0..70 {
            t.worker_seen(&format!("real-{i}"));
        }
        assert!(t.known_workers() <= 140, "{}", t.known_workers());
        assert_eq!(t.live_workers(Duration::from_secs(60)), 70);
    }
}
