//! The `g2sd` command-line tool: `g2sd <noun> <verb>`.

mod cli;

use std::process::ExitCode;

fn main() -> ExitCode {
    // candle runs its own elementwise operations (tensor additions and products outside the
    // toolkit's kernels) on a separate spinning thread pool of CANDLE_NUM_THREADS threads, one
    // caller at a time. The toolkit parallelises through rayon instead, and data-parallel
    // training calls candle from two threads at once, which that pool serialises (a two-thread
    // training step took 295 ms against 132 ms with it off). So it is off unless asked for.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        // SAFETY: no other thread exists yet, so nothing reads the environment concurrently.
        unsafe { std::env::set_var("CANDLE_NUM_THREADS", "1") };
    }
    cli::run()
}
