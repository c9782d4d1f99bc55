//! `agtrl-export`: import, export, inspect, run and embed agtrl weight files.
//!
//! See `agtrl-export --help` and agtrl-export/README.md.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use agtrl_core::model::Model;
use agtrl_export::calib::{Sample, parse_samples, synthetic};
use agtrl_export::quantize::{ActBits, QuantOptions, Rounding};
use agtrl_export::state_dict::StateDict;
use agtrl_export::{Format, Runner, compare, export, export_with, inspect, run};
use anyhow::{Context, Result, anyhow, bail};
use clap::{Parser, Subcommand};

/// Synthetic calibration observations used when none are given.
const SYNTHETIC_SAMPLES: usize = 256;
/// Seed of the synthetic calibration set (fixed: same model, same export).
const SYNTHETIC_SEED: u64 = 0x5EED;

#[derive(Parser)]
#[command(
    name = "agtrl-export",
    version,
    about = "Export AGTRL policies to the agtrl weight format (f32 / int8), inspect and run them"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// int8-weight export choices (format v2).
#[derive(clap::Args, Clone, Debug)]
struct QuantArgs {
    /// Width of every activation point: 16 (TFLite 16x8, symmetric, the default) or 8 (affine).
    #[arg(long, default_value_t = 16, value_parser = parse_bits)]
    act_bits: u8,
    /// Weight rounding: gptq (error-compensating, the default) or nearest.
    #[arg(long, value_enum, default_value_t = Rounding::Gptq)]
    rounding: Rounding,
    /// Integer LayerNorm and softmax (format version 3): no floating point between the input
    /// quantization and the head. Int8 only; not for mean attention.
    #[arg(long)]
    int_norm: bool,
}

fn parse_bits(s: &str) -> Result<u8, String> {
    match s {
        "8" => Ok(8),
        "16" => Ok(16),
        _ => Err(format!("activation width must be 8 or 16, not {s:?}")),
    }
}

impl QuantArgs {
    fn options(&self) -> QuantOptions {
        QuantOptions {
            act_bits: ActBits::All(self.act_bits),
            rounding: self.rounding,
            int_norm: self.int_norm,
        }
    }
}

#[derive(Subcommand)]
enum Command {
    /// Convert a PyTorch state_dict saved by agtrl_reference.save_safetensors.
    ImportSafetensors {
        /// The .safetensors file (config JSON under metadata key "agtrl_config").
        file: PathBuf,
        /// Output precision.
        #[arg(long, value_enum)]
        format: Format,
        /// Calibration observations for int8 (calib.json layout); default: synthetic, with a warning.
        #[arg(long)]
        calib: Option<PathBuf>,
        /// Output weight file.
        #[arg(short = 'o', long = "out")]
        out: PathBuf,
        #[command(flatten)]
        quant: QuantArgs,
    },
    /// Export the final model of an agtrl-train run folder.
    Export {
        /// The run folder (model.safetensors, config.json, calib.json).
        #[arg(long)]
        run: PathBuf,
        /// Output precision.
        #[arg(long, value_enum)]
        format: Format,
        /// Calibration observations for int8; default: the run's calib.json.
        #[arg(long)]
        calib: Option<PathBuf>,
        /// Output weight file.
        #[arg(short = 'o', long = "out")]
        out: PathBuf,
        #[command(flatten)]
        quant: QuantArgs,
    },
    /// Show config, format, tensors, sizes, checksum and quantization summary of a weight file.
    Inspect {
        /// The weight file.
        model: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Run observations through agtrl-core and print Q values, probabilities and the greedy action as JSON.
    Infer {
        /// The weight file.
        model: PathBuf,
        /// Observation JSON: {"obs": [[...]], "allow": [[...]], "available": [...]?}, a list of them, or {"samples": [...]}.
        #[arg(long)]
        input: PathBuf,
    },
    /// Generate a Rust source file with the model as a 16-byte-aligned static, for firmware.
    Embed {
        /// The weight file.
        model: PathBuf,
        /// Output .rs file.
        #[arg(short = 'o', long = "out")]
        out: PathBuf,
        /// Write the bytes inline instead of include_bytes!("<model path relative to the .rs>").
        #[arg(long)]
        inline: bool,
    },
    /// `eval` and `compare`: run weight files decentralised in the environments.
    #[command(flatten)]
    Deploy(agtrl_export::eval::DeployCommand),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match dispatch(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn dispatch(command: Command) -> Result<()> {
    match command {
        Command::ImportSafetensors {
            file,
            format,
            calib,
            out,
            quant,
        } => {
            let sd = StateDict::from_file(&file).with_context(|| format!("{}", file.display()))?;
            write_export(&sd, format, calib.as_deref(), None, &out, &quant.options())
        }
        Command::Export {
            run: dir,
            format,
            calib,
            out,
            quant,
        } => {
            let r = run::open(&dir).with_context(|| format!("{}", dir.display()))?;
            write_export(
                &r.state_dict,
                format,
                calib.as_deref(),
                r.calib.as_deref(),
                &out,
                &quant.options(),
            )
        }
        Command::Inspect { model, json } => {
            let bytes = read(&model)?;
            let m = Model::from_bytes(&bytes).map_err(|e| anyhow!("{}: {e}", model.display()))?;
            let sidecar = std::fs::read_to_string(sidecar_path(&model))
                .ok()
                .and_then(|s| serde_json::from_str(&s).ok());
            let r = inspect::report(&m, sidecar);
            if json {
                stdout(&(serde_json::to_string_pretty(&r)? + "\n"))
            } else {
                stdout(&inspect::render(&r))
            }
        }
        Command::Infer { model, input } => {
            let bytes = read(&model)?;
            let m = Model::from_bytes(&bytes).map_err(|e| anyhow!("{}: {e}", model.display()))?;
            let text = std::fs::read_to_string(&input)
                .with_context(|| format!("cannot read {}", input.display()))?;
            let samples =
                parse_samples(&text, m.config()).with_context(|| format!("{}", input.display()))?;
            let single = serde_json::from_str::<serde_json::Value>(&text)
                .map(|v| v.is_object() && v.get("samples").is_none())
                .unwrap_or(false);
            let mut runner = Runner::new();
            let mut outs = Vec::new();
            for (i, s) in samples.iter().enumerate() {
                outs.push(
                    runner
                        .run(&m, s)
                        .map_err(|e| anyhow!("{} sample {i}: {e}", input.display()))?,
                );
            }
            let json = if single {
                serde_json::to_string_pretty(&outs[0])?
            } else {
                serde_json::to_string_pretty(&outs)?
            };
            stdout(&(json + "\n"))
        }
        Command::Deploy(c) => c.run(),
        Command::Embed { model, out, inline } => {
            let bytes = read(&model)?;
            let m = Model::from_bytes(&bytes).map_err(|e| anyhow!("{}: {e}", model.display()))?;
            let c = m.config();
            let describe = format!(
                "{} ({:?}): feat_dim {} hidden {} heads {} layers {} ffn {} n_actions {} max_rows {}",
                model.display(),
                m.precision(),
                c.feat_dim,
                c.hidden,
                c.heads,
                c.layers,
                c.ffn,
                c.n_actions,
                c.max_rows
            );
            let include = if inline {
                None
            } else {
                Some(relative_include(&model, &out)?)
            };
            let src = agtrl_export::embed::generate_rs(&bytes, &describe, include.as_deref());
            write_atomic(&out, src.as_bytes())?;
            eprintln!("wrote {} ({} model bytes)", out.display(), bytes.len());
            Ok(())
        }
    }
}

/// Writes to stdout; a closed pipe (`| head`) ends the output quietly instead of panicking.
fn stdout(text: &str) -> Result<()> {
    use std::io::Write as _;
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

fn read(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))
}

fn sidecar_path(model: &Path) -> PathBuf {
    let mut s = model.as_os_str().to_owned();
    s.push(".quant.json");
    PathBuf::from(s)
}

/// The model path as `include_bytes!` in `out` must spell it.
fn relative_include(model: &Path, out: &Path) -> Result<String> {
    let model = std::path::absolute(model)?;
    let dir = std::path::absolute(out)?
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default();
    let (m, d): (Vec<_>, Vec<_>) = (model.components().collect(), dir.components().collect());
    let common = m.iter().zip(&d).take_while(|(a, b)| a == b).count();
    let mut rel = PathBuf::new();
    for _ in common..d.len() {
        rel.push("..");
    }
    for c in &m[common..] {
        rel.push(c);
    }
    rel.to_str()
        .map(str::to_string)
        .ok_or_else(|| anyhow!("model path is not UTF-8"))
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

fn write_export(
    sd: &StateDict,
    format: Format,
    calib: Option<&Path>,
    run_calib: Option<&Path>,
    out: &Path,
    opts: &QuantOptions,
) -> Result<()> {
    if opts.int_norm && format != Format::Int8 {
        bail!("--int-norm applies to --format int8 only");
    }
    let (samples, source) = calibration(sd, format, calib, run_calib)?;
    let exported = export_with(sd, format, &samples, opts)?;
    write_atomic(out, &exported.bytes)?;
    let crc = Model::from_bytes(&exported.bytes)
        .map(|m| m.container().checksum())
        .map_err(|e| anyhow!("{e}"))?;
    eprintln!(
        "wrote {}: {} bytes, {:?}, stored CRC-32 {crc:#010x}",
        out.display(),
        exported.bytes.len(),
        format
    );
    if format == Format::Int8 {
        eprintln!("largest quantization error per weight tensor (|w - q*scale|):");
        for e in &exported.errors {
            eprintln!(
                "  {:<42} {:.3e}  (max |w| {:.3}, {:.2}% of it)",
                e.name,
                e.max_abs_error,
                e.max_abs,
                100.0 * e.max_abs_error / e.max_abs.max(f32::MIN_POSITIVE)
            );
        }
        let f32_bytes = export(sd, Format::F32, &[])?.bytes;
        let f = Model::from_bytes(&f32_bytes).map_err(|e| anyhow!("{e}"))?;
        let q = Model::from_bytes(&exported.bytes).map_err(|e| anyhow!("{e}"))?;
        let acc = compare(&f, &q, &samples).map_err(|e| anyhow!("{e}"))?;
        eprintln!(
            "int8 vs f32 on the {} calibration observations ({source}): greedy agreement {:.2}%, max |dQ| {:.4}, mean |dQ| {:.4} (mean Q spread {:.3})",
            acc.samples,
            100.0 * acc.greedy_agreement,
            acc.max_logit_error,
            acc.mean_logit_error,
            acc.mean_q_spread
        );
        let sidecar = serde_json::json!({
            "calibration": source,
            "act_bits": opts.bits_label(),
            "rounding": opts.rounding,
            "int_norm": opts.int_norm,
            "tensors": exported.errors,
            "activations": exported.activations,
            "accuracy": acc,
        });
        write_atomic(
            &sidecar_path(out),
            serde_json::to_string_pretty(&sidecar)?.as_bytes(),
        )?;
    }
    Ok(())
}

fn calibration(
    sd: &StateDict,
    format: Format,
    calib: Option<&Path>,
    run_calib: Option<&Path>,
) -> Result<(Vec<Sample>, String)> {
    if format == Format::F32 {
        return Ok((Vec::new(), "none (f32)".into()));
    }
    if let Some(path) = calib.or(run_calib) {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let samples =
            parse_samples(&text, &sd.config).with_context(|| format!("{}", path.display()))?;
        eprintln!(
            "calibrating int8 on {} recorded observations from {}",
            samples.len(),
            path.display()
        );
        return Ok((samples, path.display().to_string()));
    }
    eprintln!(
        "warning: no calibration observations given (--calib, or a run's calib.json); calibrating int8 on {SYNTHETIC_SAMPLES} synthetic observations (uniform features in [-1, 1], seed {SYNTHETIC_SEED:#x}). Activation ranges of a real policy differ: pass recorded observations for deployment."
    );
    Ok((
        synthetic(&sd.config, SYNTHETIC_SAMPLES, SYNTHETIC_SEED),
        format!("{SYNTHETIC_SAMPLES} synthetic observations"),
    ))
}
