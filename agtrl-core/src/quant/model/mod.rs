//! The int8 network, one file per concern:
//!
//! * `schema.rs`: the tensor schema (activation points, linear sites, the named int8 tensors a
//!   file holds; what the exporter writes and the loader checks): [`ActPoint`],
//!   [`LinearSite`], [`expected_int8_tensors`], [`parse_int8_name`].
//! * `error.rs`: [`QuantLoadError`] (why a file does not load) and [`ScratchShortfall`].
//! * `load.rs`: [`QModel`], the validated zero-copy view, and [`QModel::from_container`].
//! * `forward.rs`: the forward pass, [`QModel::forward`] / [`QModel::forward_probed`].
//! * `scratch.rs`: [`Int8Scratch`], the caller-owned activation buffers.
//!
//! Every item is re-exported here, so its path is `quant::model::Item` whichever file holds it.

mod error;
mod forward;
mod load;
mod schema;
mod scratch;

pub use crate::le::{I16s, LeI64s};
pub use error::{QuantLoadError, ScaleProblem, ScratchShortfall};
pub(crate) use forward::MaskBits;
pub use forward::{LN_EPS, Phase, for_each_acc_i16_reference};
pub use load::{QEmbed, QLayer, QLinear, QModel};
pub use schema::{
    ACT_COLS, ACTIVATIONS, ActPoint, LayerPoint, LinearSite, NORM_SHIFTS, POINTS_PER_LAYER,
    PROB_ONE, QTensor, REQUANT_SUFFIX, SCALE_SUFFIX, activation_count, expected_int8_tensors,
    expected_int8_tensors_for, linear_sites, parse_int8_name,
};
pub use scratch::{FFN_ROWS, Int8Scratch};
