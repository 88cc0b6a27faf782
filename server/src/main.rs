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

/// Process-wide settings for training, made before any thread exists: those of
/// [`coalition_worker::threads::tune_for_training`], and `RAYON_NUM_THREADS`.
///
/// Parallelism is `--threads` (data-parallel, `worker::threads`), never inside a matmul. gemm's
/// threading threshold keeps each product on one thread, but candle still asks for the thread
/// count on every matmul, and with RAYON_NUM_THREADS unset that query reads the CPU topology
/// each time: a paper-setting run took 36 s instead of 24 s. The networks' layers call gemm
/// themselves (`rl::nn::ops`), so a library user of the worker needs nothing; the products
/// candle still takes (the gradient penalty's input gradient) are why the binary pins it to 1
/// (our own pools are sized explicitly and ignore it; `.cargo/config.toml` does the same for
/// test processes). It also sizes candle 0.11's pool for element-wise ops of ≥ 64 Ki elements
/// (`CANDLE_NUM_THREADS`, else this): at 1 it has no workers and every op runs on its caller;
/// unset, it would start one spinning worker per other core, beside our `--threads`.
#[allow(unsafe_code)]
fn process_setup() {
    coalition_worker::threads::tune_for_training();
    // SAFETY: the first statement of `main`'s work, before any thread exists, so nothing can
    // read the environment concurrently.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
}
