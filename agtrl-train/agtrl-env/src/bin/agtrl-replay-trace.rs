//! `agtrl-replay-trace <trace.json | dir>...`: replay mpe2 and JaxMARL SMAX traces (by
//! the file's header) and print the max abs errors per field and file; exit 1 if any
//! file is malformed or deviates beyond its tolerances (mpe2: 1e-9; SMAX: see
//! `agtrl_env::trace::smax`).

use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    if args.is_empty() {
        eprintln!("usage: agtrl-replay-trace <trace.json | directory>...");
        return ExitCode::from(2);
    }
    match agtrl_env::trace::replay_cli(&args) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
