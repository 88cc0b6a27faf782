//! The `coalition` binary: parses the command line and hands off to the library.

use clap::Parser;

fn main() -> std::process::ExitCode {
    process_setup();
    match coalition_server::cli::run(coalition_server::cli::Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // One line: the context and its causes joined by ": " (anyhow's `{:#}`), rather
            // than the Debug form's "Caused by:" block.
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Process-wide settings for training, made before any thread exists.
///
/// Parallelism is `--threads` (data-parallel, `worker::threads`), never inside a matmul. gemm's
/// threading threshold keeps each product on one thread, but candle still asks for the thread
/// count on every matmul, and with RAYON_NUM_THREADS unset that query reads the CPU topology
/// each time: a paper-setting run took 36 s instead of 24 s. So the binary pins it to 1 (our
/// own pools are sized explicitly and ignore it).
///
/// glibc's malloc maps every allocation over its (adaptive) threshold afresh and unmaps it on
/// free; a training step frees and reallocates megabytes of tensors, so each step paid page
/// faults and, with compute threads, a TLB shootdown per unmap (a 2-thread PPO update at the
/// paper's sizes took 16.6 ms; with the heap kept, 13.6 ms). mimalloc was slower still here.
#[allow(unsafe_code)]
fn process_setup() {
    coalition_worker::threads::single_threaded_matmuls();
    // SAFETY: the first statement of `main`'s work, before any thread exists, so nothing can
    // read the environment concurrently.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    // SAFETY: plain libc calls with constant arguments, before any allocation-heavy work.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 256 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}
