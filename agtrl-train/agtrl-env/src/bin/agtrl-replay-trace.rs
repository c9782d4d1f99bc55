//! `agtrl-replay-trace <trace.json | dir>...`: replay mpe2 and JaxMARL SMAX traces (by
//! the file's header) and print the max abs errors per field and file; exit 1 if any
//! file is malformed or deviates beyond its tolerances (mpe2: 1e-9; SMAX: see
//! `agtrl_env::trace::smax`).

use std::path::PathBuf;
use std::process::ExitCode;

use agtrl_env::trace::{json_files_in, replay_file};

fn main() -> ExitCode {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    if args.is_empty() {
        eprintln!("usage: agtrl-replay-trace <trace.json | directory>...");
        return ExitCode::from(2);
    }
    let mut files = Vec::new();
    for a in args {
        if a.is_dir() {
            match json_files_in(&a) {
                Ok(v) if v.is_empty() => {
                    eprintln!("error: no .json traces in {}", a.display());
                    return ExitCode::FAILURE;
                }
                Ok(v) => files.extend(v),
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::FAILURE;
                }
            }
        } else {
            files.push(a);
        }
    }
    let mut failed = 0;
    for f in &files {
        match replay_file(f) {
            Ok(r) => {
                println!("{r}");
                if let Err(e) = r.check() {
                    eprintln!("error: {e}");
                    failed += 1;
                }
            }
            Err(e) => {
                eprintln!("error: {e}");
                failed += 1;
            }
        }
    }
    println!("{} trace(s), {} failed", files.len(), failed);
    if failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}
