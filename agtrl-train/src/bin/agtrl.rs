//! `agtrl`: train, evaluate and plot AGTRL policies; replay mpe2 and SMAX traces.
//!
//! ```text
//! agtrl train --env spread --steps 200000 --seed 42 --out runs/spread-42
//! agtrl eval --run runs/spread-42 --episodes 100 --comm-dropout 0.4
//! agtrl plot --run runs/spread-42
//! agtrl explain --run runs/smac-42 --steps 2,10,20
//! agtrl summary runs/spread-42 runs/spread-123 runs/spread-456
//! agtrl replay-trace agtrl-train/agtrl-env/tests/fixtures/mpe agtrl-train/agtrl-env/tests/fixtures/smax
//! agtrl study run studies/tiny.toml --shard 0/2 && agtrl study report studies/tiny.toml
//! agtrl stats scores.json
//! ```
//!
//! The flags and the commands are [`agtrl_train::cli`]'s.

use std::process::ExitCode;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> ExitCode {
    agtrl_train::cli::main()
}
