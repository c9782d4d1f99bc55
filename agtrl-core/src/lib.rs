//! agtrl-core: the `no_std`, allocation-free AGTRL policy runtime.
//!
//! One agent's decision step of an AGTRL graph-transformer policy (embedding + ReLU, post-norm
//! transformer layers with masked multi-head attention, a ReLU FFN, a Q head on the agent's own
//! row, softmax policy over the available actions), exactly as the PyTorch reference
//! `fixtures/agtrl_reference.py` defines it, plus the communication graph and
//! observation builder that feed it. No heap, no `alloc`, no `unsafe` (except
//! [`quant::dsp`]'s Armv7E-M DSP assembly and, on x86-64 hosts with the `std` feature,
//! the AVX2 + FMA intrinsics behind [`simd`]), no panics on any input:
//! weights are a validated zero-copy view over bytes (they can stay in flash), activations
//! live in a caller-owned [`scratch::Scratch`] sized by const generics.
//!
//! ```
//! use agtrl_core::config::ModelConfig;
//! use agtrl_core::format::{self, Precision, TensorData, TensorSpec, expected_tensors};
//! use agtrl_core::model::Model;
//! use agtrl_core::policy::step;
//! use agtrl_core::scratch::Scratch;
//!
//! // A paper-sized network (hidden 32, 4 heads, 2 layers, FFN 64) for 6 features, 5 actions.
//! let config = ModelConfig::new(6, 5);
//!
//! // Write a weight file from named tensors (PyTorch state_dict names and shapes); here every
//! // weight is a small deterministic number. Exporters do the same with trained weights.
//! let keys: Vec<_> = expected_tensors(&config).collect();
//! let names: Vec<String> = keys.iter().map(|k| k.to_string()).collect();
//! let shapes: Vec<Vec<u32>> =
//!     keys.iter().map(|k| k.expected_shape(&config).unwrap().dims().to_vec()).collect();
//! let values: Vec<Vec<f32>> = shapes
//!     .iter()
//!     .map(|s| (0..s.iter().product::<u32>()).map(|i| ((i % 7) as f32 - 3.0) / 16.0).collect())
//!     .collect();
//! let specs: Vec<TensorSpec<'_>> = (0..keys.len())
//!     .map(|i| TensorSpec { name: &names[i], shape: &shapes[i], data: TensorData::F32(&values[i]) })
//!     .collect();
//! let mut file = vec![0u8; format::required_len(&config, Precision::F32, &specs)?];
//! format::write_model(&mut file, &config, Precision::F32, &specs)?;
//!
//! // Load (validates everything once; borrows `file`) and run one step for 3 rows:
//! // row 0 is the agent, rows 1-2 neighbours; row 0 attends to all, the others to themselves.
//! let model = Model::from_bytes(&file)?;
//! let obs = [
//!     0.1, 0.2, 0.0, 0.3, 1.0, 0.0, // self     (… AG_IN = 1, IS_AG = 0)
//!     0.5, -0.2, 0.1, 0.0, 0.0, 1.0, // teammate (… AG_IN = 0, IS_AG = 1)
//!     -0.4, 0.9, 0.2, 0.1, 0.0, 0.0, // landmark
//! ];
//! let allow = [0b111, 0b010, 0b100]; // bit k of allow[j]: row j may attend to row k
//! let available = [true, true, false, true, true];
//! let mut scratch = Scratch::<8, 32, 64, 5>::new(); // up to 8 rows; reused every step
//! let out = step(&model, &obs, &allow, Some(&available), &mut scratch)?;
//!
//! assert_eq!(out.q.len(), 5);
//! assert!(available[out.greedy]);
//! assert_eq!(out.probs[2], 0.0); // unavailable action
//! assert!((out.probs.iter().sum::<f32>() - 1.0).abs() < 1e-6);
//! let action = out.sample(0.42)?; // caller-drawn uniform in [0, 1), e.g. `Rng::next_f32`
//! assert!(available[action]);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # Modules
//! * [`config`]: [`config::ModelConfig`] (hyperparameters) and [`config::AttentionKind`]
//!   (softmax attention, and the "w/o Adaptive" / "w/o Transformer" ablation kinds).
//! * [`format`]: the versioned weight container (reader, writer, tensor names); see `FORMAT.md`.
//! * [`model`]: [`model::Model::from_bytes`], the validated zero-copy weights.
//! * [`policy`]: [`policy::step`], [`policy::step_observation`], [`policy::sample`].
//! * [`scratch`]: [`scratch::Scratch`], the caller-owned activation buffers.
//! * [`kernels`]: the f32 slice kernels the forward pass is made of.
//! * [`le`]: the little-endian views every tensor is read through in place ([`le::LeF32`],
//!   [`le::I16s`], [`le::LeI64s`]) and the header's field reads.
//! * [`error`]: [`error::LoadError`], [`error::StepError`], [`error::WriteError`].
//! * [`graph`], [`obs`], [`rng`]: communication graph, observation matrix, PRNG.
//! * [`simd`]: which host kernels run (AVX2 + FMA with the `std` feature on x86-64).
//! * [`quant`]: the int8 path (same loader and step API; the file's precision tag selects it):
//!   [`quant::fixed`] (fixed-point requantization), [`quant::kernels`] (int8 linear kernels),
//!   [`quant::dsp`] (the Armv7E-M assembly) and [`quant::model`], the int8 network in one file
//!   per concern: its tensor schema (what the exporter writes), its load errors, the loader
//!   into a validated [`quant::QModel`], the forward pass and the [`quant::Int8Scratch`].
//!
//! Cargo features, both off by default: `std` (host SIMD kernels chosen at run time, see
//! [`simd`]) and `small` (code size first, for flash-bound firmware: the int8 linear layers
//! run one general kernel, Armv7E-M targets the portable code instead of [`quant::dsp`]'s
//! assembly blocks, a few other loops keep one copy, CRC-32 runs without its table; the same
//! bits, more instructions per step).
#![no_std]
// `deny`, not `forbid`: quant::dsp alone allows it (register-only Armv7E-M asm).
#![deny(unsafe_code)]
#![deny(missing_docs)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::panic,
        clippy::indexing_slicing
    )
)]

#[cfg(feature = "std")]
extern crate std;

pub mod config;
pub mod error;
pub mod format;
pub mod graph;
pub mod kernels;
pub mod le;
pub mod model;
pub mod obs;
pub mod policy;
pub mod quant;
pub mod rng;
pub mod scratch;
pub mod simd;
