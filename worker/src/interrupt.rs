//! Cooperative interruption of long work inside one call — building a trainer (recording τ_E,
//! initialising large networks) and the BC warm start — for the job runner's cancel and lost
//! lease, which the training loop otherwise checks only between iterations.
//!
//! The runner installs a probe for the thread that does the work ([`scoped`]); long loops ask
//! [`requested`] and give up with an error. A probe is per thread, not per process, because a
//! test process runs several trainers side by side. Where nothing is installed (the CLI, the
//! lab, tests) `requested` is always false.

use std::cell::RefCell;
use std::sync::Arc;

/// True once the work should stop.
pub type Probe = Arc<dyn Fn() -> bool + Send + Sync>;

thread_local! {
    static PROBE: RefCell<Option<Probe>> = const { RefCell::new(None) };
}

/// Runs `f` with `probe` installed for this thread (the one installed before is restored
/// afterwards, also on a panic).
pub fn scoped<R>(probe: Option<Probe>, f: impl FnOnce() -> R) -> R {
    struct Restore(Option<Probe>);
    impl Drop for Restore {
        fn drop(&mut self) {
            PROBE.with(|p| *p.borrow_mut() = self.0.take());
        }
    }
    let _restore = Restore(PROBE.with(|p| p.replace(probe)));
    f()
}

/// The probe installed for this thread: to carry it onto another thread with [`scoped`].
pub fn current() -> Option<Probe> {
    PROBE.with(|p| p.borrow().clone())
}

/// Whether the installed probe says stop (false without one).
pub fn requested() -> bool {
    PROBE.with(|p| p.borrow().as_ref().is_some_and(|probe| probe()))
}

/// The message of the errors long loops give up with.
pub const MESSAGE: &str = "interrupted: the job was cancelled or its lease lost";

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicBool, Ordering};

    #[test]
    fn a_probe_holds_only_inside_its_scope_and_only_on_its_thread() {
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let probe: Probe = Arc::new(move || s.load(Ordering::SeqCst));
        assert!(!requested());
        scoped(Some(probe), || {
            assert!(!requested());
            stop.store(true, Ordering::SeqCst);
            assert!(requested());
            assert!(!std::thread::scope(|t| t.spawn(requested).join().unwrap()));
            let carried = current();
            assert!(std::thread::scope(|t| t
                .spawn(|| scoped(carried, requested))
                .join()
                .unwrap()));
        });
        assert!(!requested());
    }
}
