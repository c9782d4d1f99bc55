//! The int8 forward pass ([`QModel::forward`], [`QModel::forward_probed`]) of a model validated by
//! [`QModel::from_container`], with the per-step helpers it is made of.
//!
//! # Where each step runs (and what it needs from the target)
//! "act" is an activation code, 16-bit symmetric or 8-bit affine per point as the file says
//! (the exporter's default: 16 bits everywhere), always held in an `i16`.
//!
//! | step | arithmetic |
//! |---|---|
//! | input quantization (`obs` f32 → act) | f32 divide + round per feature |
//! | embed | **act × int16 weights → int64, TFLite int64 requantization** (`feat_dim × hidden` MACs) |
//! | in_proj, out_proj / message, linear1, linear2 | **act × int8 weights → int32, integer requantization** |
//! | attention scores `q·k` | **act × act → int64** |
//! | softmax over allowed keys | f32 (`libm::expf`), probabilities then rounded to Q15 |
//! | attention-weighted values `p·v` | **Q15 × act → int32, integer requantization** |
//! | residual add + LayerNorm | f32 (dequantize, normalize with `libm::sqrtf`, requantize) |
//! | head | act × int8 → int32, then one f32 multiply per action (Q values are f32) |
//!
//! In an int-norm model ([`crate::format::Precision::Int8IntNorm`]) softmax and LayerNorm (with
//! its residual add) are integer too ([`crate::quant::intnorm`]), the residual stream is carried
//! in codes (no f32 residual), and only the input quantization and the head's dequantization use
//! f32.
//!
//! All MACs of the linear layers and of `q·k`, `p·v` are integer. Softmax, LayerNorm and the
//! input/output conversions are the documented mixed-precision part: `O(rows² · heads)` exps and
//! `O(rows · hidden)` flops per layer, a few percent of the step on a Cortex-M4F. On a target
//! without an FPU (thumbv6m) they run in soft float — correct and identical, only slower.
//!
//! **Bit-identical on host and microcontroller.** The integer parts are exact by construction.
//! The f32 parts use only IEEE-754 operations that are correctly rounded on every target (`+ - * /`),
//! `libm`'s software `expf`/`sqrtf`/`roundf` (the same Rust code everywhere, never a platform
//! libm), a fixed evaluation order, and Rust never contracts `a * b + c` into an FMA. So the same
//! model and inputs give the same bits on x86-64, thumbv7em-none-eabihf and thumbv6m-none-eabi.

use core::ops::Range;

use super::{ActPoint, FFN_ROWS, Int8Scratch, LayerPoint, PROB_ONE, QModel, ScratchShortfall};
use crate::config::{AttentionKind, MAX_ROWS};
use crate::le::LeF32;
use crate::quant::fixed::{Multiplier64, QuantizedMultiplier, i64_to_f32, round_to_i32};
use crate::quant::intnorm::{NormOut, NormQ, layer_norm_row, softmax_q15};
use crate::quant::kernels::{LeI32s, LinearQ, OutCodes, Requant, dot_i16_i64, dot_i16_le_i64};
use crate::quant::{ActQuant, BITS_16};

/// LayerNorm epsilon (PyTorch's default, as in the reference).
pub const LN_EPS: f32 = 1e-5;
/// Attention outputs accumulated per pass over the keys in `p·v`.
const PV_LANES: usize = 8;

impl<'a, const L: usize> QModel<'a, L> {
    /// The forward pass: `rows` observation rows (`obs` is `rows × feat_dim`, row 0 = self),
    /// `allow[j]` bit `k` ⇔ row `j` may attend to row `k`, into `q_out[..n_actions]` (f32 Q
    /// values). `residual` are two f32 `[R][H]` buffers (the f32 scratch's, unused by int8
    /// models) that carry the residual stream in f32: every LayerNorm reads its residual input
    /// exactly and writes its output both in f32 (the next residual) and as activation codes
    /// (the next matrix multiply's input). After the call `residual.0[r]` is row `r`'s final
    /// hidden state (float-norm models; an int-norm model carries its residual stream in codes
    /// and leaves both buffers untouched, see [`QModel::forward_int_norm`]). The caller (the step API) has validated the inputs; this function stays
    /// total regardless (short buffers are treated as zero-padded, never indexed out of bounds).
    ///
    /// # Errors
    /// [`ScratchShortfall`] when the scratch's const dimensions are smaller than the model.
    pub fn forward<const R: usize, const H: usize, const F: usize>(
        &self,
        obs: &[f32],
        allow: &[u64],
        s: &mut Int8Scratch<R, H, F>,
        residual: (&mut [[f32; H]; R], &mut [[f32; H]; R]),
        q_out: &mut [f32],
    ) -> Result<(), ScratchShortfall> {
        self.forward_probed(obs, allow, s, residual, q_out, &mut |_| {})
    }

    /// [`QModel::forward`] with `probe(phase)` called each time the pass enters a
    /// [`Phase`] (a profiler's hook: the firmware brackets each phase with instruction-count
    /// markers). The same arithmetic in the same order, so the same bits; with a no-op probe
    /// (what `forward` passes) the calls compile away.
    ///
    /// # Errors
    /// As [`QModel::forward`].
    pub fn forward_probed<const R: usize, const H: usize, const F: usize>(
        &self,
        obs: &[f32],
        allow: &[u64],
        s: &mut Int8Scratch<R, H, F>,
        residual: (&mut [[f32; H]; R], &mut [[f32; H]; R]),
        q_out: &mut [f32],
        probe: &mut impl FnMut(Phase),
    ) -> Result<(), ScratchShortfall> {
        let (a, b) = residual;
        self.run::<R, H, F, false>(obs, allow, s, (&mut a[..], &mut b[..]), q_out, probe)
    }

    /// The int-norm forward pass ([`crate::format::Precision::Int8IntNorm`] models) without
    /// the f32 residual buffers, which that scheme does not use: the same bits as
    /// [`QModel::forward_probed`] with `2·R·H·4` bytes less RAM (what a size-only firmware
    /// needs).
    ///
    /// # Errors
    /// As [`QModel::forward`]; [`ScratchShortfall::Residual`] for a float-norm model.
    pub fn forward_int_norm<const R: usize, const H: usize, const F: usize>(
        &self,
        obs: &[f32],
        allow: &[u64],
        s: &mut Int8Scratch<R, H, F>,
        q_out: &mut [f32],
        probe: &mut impl FnMut(Phase),
    ) -> Result<(), ScratchShortfall> {
        if !self.int_norm || matches!(self.config.attention, AttentionKind::Mean) {
            return Err(ScratchShortfall::Residual);
        }
        self.run::<R, H, F, true>(obs, allow, s, (&mut [], &mut []), q_out, probe)
    }

    /// The pass of both entry points. `INT_ONLY` (the int-norm entry point, whose model the
    /// caller has checked to be int-norm and not [`AttentionKind::Mean`]) fixes the scheme at
    /// compile time, so that instantiation holds no f32 LayerNorm, softmax or residual code.
    fn run<const R: usize, const H: usize, const F: usize, const INT_ONLY: bool>(
        &self,
        obs: &[f32],
        allow: &[u64],
        s: &mut Int8Scratch<R, H, F>,
        residual: (&mut [[f32; H]], &mut [[f32; H]]),
        q_out: &mut [f32],
        probe: &mut impl FnMut(Phase),
    ) -> Result<(), ScratchShortfall> {
        let cfg = &self.config;
        let int_norm = INT_ONLY || self.int_norm;
        let (d, h) = (cfg.feat_dim, cfg.hidden);
        let rows = allow.len().min(MAX_ROWS);
        if rows > R {
            return Err(ScratchShortfall::Rows { needed: rows });
        }
        if h > H {
            return Err(ScratchShortfall::Hidden { needed: h });
        }
        if cfg.ffn > F || d > F {
            return Err(ScratchShortfall::Ffn {
                needed: cfg.ffn.max(d),
            });
        }
        let heads = cfg.heads.max(1);
        let dh = h / heads;
        // Flat views of the scratch, each `rows × width`, row stride = the *model* width.
        let Int8Scratch {
            scores,
            x,
            q,
            k,
            v,
            ctx,
            ffn,
            row_f32,
        } = s;
        let (res_a, res_b) = residual;
        let x = x.as_flattened_mut();
        let q = q.as_flattened_mut();
        let k = k.as_flattened_mut();
        let v = v.as_flattened_mut();
        let ctx = ctx.as_flattened_mut();
        let ffn = ffn.as_flattened_mut();

        // 1. Quantize the observation rows (staged in the FFN buffer, as many rows as it
        //    holds), then per channel, with its weights, bias, requantization and residual scale
        //    read once: embed + ReLU of every staged row. One int64 accumulator feeds both the
        //    activation code (integer requantization, fused ReLU) and the f32 residual.
        probe(Phase::Embed);
        let a_in = self.activation(ActPoint::Input);
        let a_emb = self.activation(ActPoint::Embed);
        let emb = &self.embed;
        let f32_res = !int_norm;
        let per_block = (ffn.len() / d.max(1)).max(1);
        // x86-64 with AVX2: each channel's bias, requantization and residual scale for the
        // vector embedding, prepared once for every block of staged rows.
        #[cfg(agtrl_avx2)]
        let avx2_embed = crate::simd::x86::Avx2Fma::detect()
            .filter(|_| h <= 64)
            .map(|isa| {
                let mut chan = [crate::simd::x86::EmbedChannel::default(); 64];
                for (c, ch) in chan.iter_mut().enumerate().take(h) {
                    let rq = Multiplier64::new(emb.requant.get(2 * c), emb.requant.get(2 * c + 1));
                    let (reduced, shift, round) = rq.parts();
                    *ch = crate::simd::x86::EmbedChannel {
                        bias: emb.bias.get(c),
                        reduced,
                        shift,
                        round,
                        scale: a_in.scale * emb.w_scale.at(c),
                    };
                }
                (isa, chan)
            });
        for r0 in (0..rows).step_by(per_block) {
            let n = (rows - r0).min(per_block);
            for (i, dst) in ffn.iter_mut().enumerate().take(n * d) {
                *dst = a_in.quantize(obs.get(r0 * d + i).copied().unwrap_or(0.0)) as i16;
            }
            let staged = ffn.get(..n * d).unwrap_or(&[]);
            // The code range after the fused ReLU ([`store`] with `relu`), read once.
            let (zp, hi) = (a_emb.zero_point, a_emb.qmax());
            let zp16 = zp == 0 && hi == 32767;
            let x_rows = x.get_mut(r0 * h..).unwrap_or(&mut []);
            let res_rows = res_a.get_mut(r0..).unwrap_or(&mut []);
            // x86-64 with AVX2: every staged row through 8 channels at a time, in f64 lanes
            // that hold the integer sums exactly (the same codes and residuals).
            #[cfg(agtrl_avx2)]
            if let Some((isa, chan)) = &avx2_embed {
                let res = if f32_res { Some(&mut *res_rows) } else { None };
                let w = emb.weights.as_bytes();
                if isa.embed_rows((staged, n, d), w, chan, (&mut *x_rows, h), res, (zp, hi)) {
                    continue;
                }
            }
            for c in 0..h {
                let wrow = emb
                    .weights
                    .as_bytes()
                    .get(2 * c * d..2 * (c + 1) * d)
                    .unwrap_or(&[]);
                let bias = emb.bias.get(c);
                let rq = Multiplier64::new(emb.requant.get(2 * c), emb.requant.get(2 * c + 1));
                if !f32_res {
                    // The int-norm scheme's residual stream is the codes themselves.
                    let rows_out = x_rows.chunks_exact_mut(h.max(1));
                    for (xin, xrow) in staged.chunks_exact(d.max(1)).zip(rows_out) {
                        let acc = dot_i16_le_i64(xin, wrow, bias);
                        if let Some(slot) = xrow.get_mut(c) {
                            let y = rq.apply(acc);
                            *slot = if zp16 {
                                y.clamp(0, 32767)
                            } else {
                                y.saturating_add(zp).clamp(zp, hi)
                            } as i16;
                        }
                    }
                    continue;
                }
                let scale = a_in.scale * emb.w_scale.at(c);
                let rows_out = x_rows.chunks_exact_mut(h.max(1)).zip(res_rows.iter_mut());
                for (xin, (xrow, rrow)) in staged.chunks_exact(d.max(1)).zip(rows_out) {
                    let acc = dot_i16_le_i64(xin, wrow, bias);
                    if let Some(slot) = xrow.get_mut(c) {
                        let y = rq.apply(acc);
                        // The default 16-bit point (zero point 0): one `USAT`.
                        *slot = if zp16 {
                            y.clamp(0, 32767)
                        } else {
                            y.saturating_add(zp).clamp(zp, hi)
                        } as i16;
                    }
                    if let Some(slot) = rrow.get_mut(c) {
                        // `.max(0.0)` as libm's `fmaxf` gives it, without the call.
                        let y = i64_to_f32(acc) * scale;
                        *slot = if y.is_nan() || y < 0.0 { 0.0 } else { y };
                    }
                }
            }
        }

        for (l, layer) in self.layers.iter().enumerate().take(cfg.layers) {
            let pt = |p| self.activation(ActPoint::Layer(l as u8, p));
            let (a_ctx, a_mix) = (pt(LayerPoint::Context), pt(LayerPoint::Mix));
            // The head reads row 0 only, so the last layer updates row 0 only (keys and values
            // still come from every row); earlier layers update every row.
            let out_rows = if l + 1 == cfg.layers { 1 } else { rows };
            // 2. Mixing sub-layer → `q` holds `mix` afterwards.
            match cfg.attention {
                AttentionKind::Mean => {
                    if INT_ONLY {
                        // Never taken: `forward_int_norm` declines Mean models on entry.
                        return Err(ScratchShortfall::Residual);
                    }
                    // a_v = h_v + mean_{u ∈ N(v)} h_u (f32), quantized to the context point.
                    for (i, mask) in allow.iter().enumerate().take(out_rows) {
                        let others = mask & !(1u64 << i) & row_mask(rows);
                        let n = others.count_ones();
                        for c in 0..h {
                            let own = res_at(res_a, i, c);
                            let mut sum = 0f32;
                            for j in (0..rows).filter(|j| others >> j & 1 == 1) {
                                sum += res_at(res_a, j, c);
                            }
                            let mean = if n == 0 { 0.0 } else { sum / n as f32 };
                            set(ctx, i * h + c, a_ctx.quantize(own + mean) as i16);
                        }
                    }
                    probe(Phase::Dense);
                    linear_rows(
                        &layer.mix_in.linear,
                        ctx,
                        out_rows,
                        0..h,
                        (q, h),
                        a_mix,
                        true,
                    );
                }
                AttentionKind::Softmax | AttentionKind::Uniform => {
                    let (a_q, a_k, a_v) = (
                        pt(LayerPoint::Query),
                        pt(LayerPoint::Key),
                        pt(LayerPoint::Value),
                    );
                    // in_proj: one linear, three output points; queries only for the rows this
                    // layer updates, keys and values for every row.
                    probe(Phase::Dense);
                    in_proj(
                        &layer.mix_in.linear,
                        x,
                        (out_rows, rows),
                        h,
                        [q, k, v],
                        [a_q, a_k, a_v],
                    );
                    probe(Phase::Attention);
                    let uniform = matches!(cfg.attention, AttentionKind::Uniform);
                    // The f32 softmax's score scale (unused by the integer softmax).
                    let alpha = if int_norm || uniform {
                        0.0
                    } else {
                        a_q.scale * a_k.scale / libm::sqrtf(dh as f32)
                    };
                    // 16-bit query and key points (zero point 0): the scores run on SMLALD.
                    let zp0 = a_q.zero_point == 0 && a_k.zero_point == 0;
                    let QuantizedMultiplier { multiplier, shift } = layer.ctx_requant;
                    let ctx_rq = Requant::new(multiplier, shift);
                    let mut probs = [0i32; MAX_ROWS];
                    let mut z = [0f32; MAX_ROWS];
                    let score_rq =
                        Multiplier64::new(layer.score_rq.multiplier, layer.score_rq.shift);
                    // Scores computed ahead of the softmax (x86-64 with AVX2).
                    #[cfg(agtrl_avx2)]
                    let mut pre_scores = [0i64; MAX_ROWS];
                    for hd in 0..heads {
                        let off = hd * dh;
                        for (i, mask) in allow.iter().enumerate().take(out_rows) {
                            let mask = mask & row_mask(rows);
                            let qi = window(q, i * h + off, dh);
                            // x86-64 with AVX2, 8-wide heads with zero points 0: every allowed
                            // key's score up front (the same exact int64 sums).
                            #[cfg(agtrl_avx2)]
                            let pre = match (zp0, <&[i16; 8]>::try_from(qi)) {
                                (true, Ok(a)) => crate::simd::x86::Avx2Fma::detect().map(|isa| {
                                    isa.scores8(a, k, (h, off), mask, &mut pre_scores);
                                    &pre_scores
                                }),
                                _ => None,
                            };
                            // |codes| <= 2^16 after the zero points: int64.
                            let score = |j: usize| -> i64 {
                                #[cfg(agtrl_avx2)]
                                if let Some(pre) = pre {
                                    return pre.get(j).copied().unwrap_or(0);
                                }
                                let kj = window(k, j * h + off, dh);
                                if let (true, Ok(a), Ok(b)) =
                                    (zp0, <&[i16; 8]>::try_from(qi), <&[i16; 8]>::try_from(kj))
                                {
                                    // The paper's head size: four SMLALD, unrolled.
                                    dot_i16_i64(a, b)
                                } else if zp0 {
                                    dot_i16_i64(qi, kj)
                                } else {
                                    let mut acc = 0i64;
                                    for (a, b) in qi.iter().zip(kj) {
                                        acc += i64::from(i32::from(*a) - a_q.zero_point)
                                            * i64::from(i32::from(*b) - a_k.zero_point);
                                    }
                                    acc
                                }
                            };
                            if int_norm && !uniform {
                                // Int-norm files: the integer softmax (uniform attention is
                                // integer already).
                                attention_probs_int(
                                    mask,
                                    rows,
                                    score,
                                    score_rq,
                                    (&mut scores[..], &mut z),
                                    &mut probs,
                                    probe,
                                );
                            } else {
                                // An int-norm model gets here only with uniform attention;
                                // `|| int_norm` says so, which leaves the f32 softmax out of
                                // `forward_int_norm`'s instantiation.
                                attention_probs(
                                    mask,
                                    rows,
                                    uniform || int_norm,
                                    |j| i64_to_f32(score(j)) * alpha,
                                    &mut z,
                                    &mut probs,
                                    probe,
                                );
                            }
                            // p·v, PV_LANES outputs of the head per pass over the keys (the
                            // same sums in the same key order as one output at a time).
                            // Σ_j P_j <= 2^15 + rows/2 and |v - zp| <= 2^15 + 255: the sum
                            // stays below 2^31.
                            for t0 in (0..dh).step_by(PV_LANES) {
                                let n = (dh - t0).min(PV_LANES);
                                let mut acc = [0i32; PV_LANES];
                                let at = (h, off + t0, n);
                                pv_accumulate(&probs, mask, v, at, a_v.zero_point, &mut acc);
                                let at = i * h + off + t0;
                                let acc = acc.get(..n).unwrap_or(&[]);
                                store_ctx(acc, ctx_rq, a_ctx, ctx.get_mut(at..at + n));
                            }
                        }
                    }
                    let lin = &layer.out_proj.linear;
                    probe(Phase::Dense);
                    linear_rows(lin, ctx, out_rows, 0..h, (q, h), a_mix, false);
                }
            }
            // 3. norm1(x + mix) → `k`.
            let a_n1 = pt(LayerPoint::Norm1);
            probe(Phase::Norm);
            if int_norm {
                let o = norm_out(a_n1, layer.norm_shift[0]);
                let gb = (layer.norms_int[0], layer.norms_int[1]);
                let tmp = bytemuck::cast_slice_mut::<f32, i32>(&mut row_f32[..]);
                layer_norm_rows_int(&layer.int_norm[0], (x, q), gb, o, k, (out_rows, h), tmp);
            } else {
                layer_norm_rows(
                    res_a,
                    (q, a_mix),
                    (layer.norms[0], layer.norms[1]),
                    (res_b, k, a_n1),
                    out_rows,
                    h,
                    row_f32,
                );
            }
            // 4. FFN: relu(linear1) → a hidden buffer, linear2 → `v`, several rows per kernel
            // call (so the kernel's row tiles reuse every weight word and each channel's set-up
            // is paid once per call). The hidden rows go to the context buffer, which is dead
            // until the next layer's attention, when it holds more rows than the FFN buffer
            // (R·H / F: 8 rows for R = 16, H = 32, F = 64); else to the FFN buffer, FFN_ROWS
            // at a time. Each row is computed alone, so the chunking does not change a bit.
            let (a_fh, a_fo) = (pt(LayerPoint::FfnHidden), pt(LayerPoint::FfnOut));
            let f = cfg.ffn;
            let per = ctx.len().checked_div(f).unwrap_or(0).max(FFN_ROWS);
            probe(Phase::Dense);
            for r in (0..out_rows).step_by(per) {
                let n = (out_rows - r).min(per);
                let hidden: &mut [i16] = if n > FFN_ROWS { &mut *ctx } else { &mut *ffn };
                let n1 = k.get(r * h..(r + n) * h).unwrap_or(&[]);
                linear_rows(&layer.linear1.linear, n1, n, 0..f, (hidden, f), a_fh, true);
                let out = v.get_mut(r * h..(r + n) * h).unwrap_or(&mut []);
                let hid = hidden.get(..n * f).unwrap_or(&[]);
                linear_rows(&layer.linear2.linear, hid, n, 0..h, (out, h), a_fo, false);
            }
            // 5. norm2(norm1 + ffn) → `x`, the next layer's input.
            probe(Phase::Norm);
            if int_norm {
                let o = norm_out(pt(LayerPoint::Norm2), layer.norm_shift[1]);
                let gb = (layer.norms_int[2], layer.norms_int[3]);
                let tmp = bytemuck::cast_slice_mut::<f32, i32>(&mut row_f32[..]);
                layer_norm_rows_int(&layer.int_norm[1], (k, v), gb, o, x, (out_rows, h), tmp);
                continue;
            }
            layer_norm_rows(
                res_b,
                (v, a_fo),
                (layer.norms[2], layer.norms[3]),
                (res_a, x, pt(LayerPoint::Norm2)),
                out_rows,
                h,
                row_f32,
            );
        }
        // 6. Head on row 0: int32 accumulators, dequantized per action in f32.
        probe(Phase::Dense);
        let a_last = self.activation(ActPoint::layer_input(cfg.layers));
        let row0 = x.get(..h).unwrap_or(&[]);
        let n = cfg.n_actions;
        let head = |c: usize, acc: i32| acc as f32 * (a_last.scale * self.head.w_scale.at(c));
        if cfg!(feature = "small") {
            // One output at a time: no second copy of the tile walk.
            for (c, out) in q_out
                .iter_mut()
                .enumerate()
                .take(n.min(self.head.linear.out_features))
            {
                *out = head(c, self.head.linear.accumulate_i16(row0, c));
            }
        } else {
            self.head
                .linear
                .for_each_acc_i16(row0, 1, 0..n, |_, c, acc| {
                    if let Some(out) = q_out.get_mut(c) {
                        *out = head(c, acc);
                    }
                });
        }
        probe(Phase::Rest);
        Ok(())
    }
}

/// The portable scalar definition of [`LinearQ::for_each_acc_i16`] (same visits, same
/// values; in row-major order). Both wrap on overflow; the loader has proven that none
/// happens on a validated model ([`crate::quant::acc_fits_i32`]).
pub fn for_each_acc_i16_reference(
    lin: &LinearQ<'_>,
    input: &[i16],
    rows: usize,
    channels: Range<usize>,
    mut sink: impl FnMut(usize, usize, i32),
) {
    let k = lin.in_features;
    let end = channels.end.min(lin.out_features);
    for r in 0..rows {
        let Some(x) = input.get(r * k..r * k + k) else {
            return;
        };
        for c in channels.start..end {
            let w = lin.weights.window(c * k, k);
            let mut acc = lin.bias.get(c);
            for (a, b) in x.iter().zip(w) {
                acc = acc.wrapping_add(i32::from(*a) * i32::from(*b as i8));
            }
            sink(r, c, acc);
        }
    }
}

/// in_proj: one int8-weight linear with three output points (query, key, value) written to
/// three buffers; queries only for the first `q_rows` rows, keys and values for all `rows`.
fn in_proj(
    lin: &LinearQ<'_>,
    x: &[i16],
    (q_rows, rows): (usize, usize),
    h: usize,
    [q, k, v]: [&mut [i16]; 3],
    acts: [ActQuant; 3],
) {
    for (part, (dst, a, n)) in [(q, acts[0], q_rows), (k, acts[1], rows), (v, acts[2], rows)]
        .into_iter()
        .enumerate()
    {
        lin.requant_i16(
            x,
            n,
            part * h..(part + 1) * h,
            &mut out_codes(dst, h, a, false),
        );
    }
}

/// `rows` rows of one int8-weight linear layer, channels `channels`, requantized to the
/// activation point `a` (fused ReLU when `relu`) into `out` (row stride `out.1`, channel
/// `channels.start` at column 0).
fn linear_rows(
    lin: &LinearQ<'_>,
    input: &[i16],
    rows: usize,
    channels: Range<usize>,
    (out, stride): (&mut [i16], usize),
    a: ActQuant,
    relu: bool,
) {
    lin.requant_i16(input, rows, channels, &mut out_codes(out, stride, a, relu));
}

/// The kernel's view of an output buffer at activation point `a`: the point's zero point and
/// code range (from below the zero point after a ReLU), as [`store`] clamps.
fn out_codes(buf: &mut [i16], stride: usize, a: ActQuant, relu: bool) -> OutCodes<'_> {
    OutCodes {
        buf,
        stride,
        zero_point: a.zero_point,
        lo: if relu { a.zero_point } else { a.qmin() },
        hi: a.qmax(),
    }
}

/// A requantized value plus the point's zero point, clamped to its code range (and from below
/// to the zero point after a ReLU).
#[inline]
fn store(y: i32, a: ActQuant, relu: bool) -> i16 {
    let lo = if relu { a.zero_point } else { a.qmin() };
    y.saturating_add(a.zero_point).clamp(lo, a.qmax()) as i16
}

/// The set bits of a 64-bit mask in ascending order (the keys a query may attend to): the
/// low word first, each bit found with one count-trailing-zeros, so blocked keys cost nothing.
#[derive(Clone, Copy)]
pub(crate) struct MaskBits {
    lo: u32,
    hi: u32,
}

impl MaskBits {
    #[inline(always)]
    pub(crate) fn new(mask: u64) -> Self {
        Self {
            lo: mask as u32,
            hi: (mask >> 32) as u32,
        }
    }
}

impl Iterator for MaskBits {
    type Item = usize;
    #[inline(always)]
    fn next(&mut self) -> Option<usize> {
        if self.lo != 0 {
            let j = self.lo.trailing_zeros();
            self.lo &= self.lo - 1;
            Some(j as usize)
        } else if self.hi != 0 {
            let j = self.hi.trailing_zeros();
            self.hi &= self.hi - 1;
            Some(32 + j as usize)
        } else {
            None
        }
    }
}

/// The context outputs `acc` of one head requantized (`rq`) and stored as codes of point `a`
/// into `out` (`None`: out of range, dropped). Armv7E-M, 16-bit point with zero point 0 and a
/// right shift: the `asm!` store loop ([`crate::quant::dsp::requant_store_i16`], the same bits);
/// else one output at a time.
#[inline(always)]
fn store_ctx(acc: &[i32], rq: Requant, a: ActQuant, out: Option<&mut [i16]>) {
    let Some(out) = out else {
        return;
    };
    #[cfg(all(target_arch = "arm", agtrl_dsp))]
    if let Some(p) = rq.right_shift()
        && a.zero_point == 0
        && a.qmin() == -32768
        && a.qmax() == 32767
    {
        crate::quant::dsp::requant_store_i16(acc, p, crate::quant::dsp::Clamp16::Full, out, 1);
        return;
    }
    // x86-64 with AVX2: 8 outputs in one vector (the same integer operations).
    #[cfg(agtrl_avx2)]
    if let (Some((m, half, sh)), Ok(acc8), Ok(out8)) = (
        rq.right_shift(),
        <&[i32; 8]>::try_from(acc),
        <&mut [i16; 8]>::try_from(&mut *out),
    ) && let Some(isa) = crate::simd::x86::Avx2Fma::detect()
        && isa.requant_store8(
            acc8,
            (m, half, sh as i32),
            (a.zero_point, a.qmin(), a.qmax()),
            out8,
        )
    {
        return;
    }
    for (slot, v) in out.iter_mut().zip(acc) {
        *slot = store(rq.apply(*v), a, false);
    }
}

/// `acc[t] += Σ_j p_j·(v[j·h + base + t] − zp)` for `t < n` over the keys `j` of `mask` with
/// `p_j ≠ 0`, wrapping (the caller bounds the sum below 2^31).
///
/// On Armv7E-M, for a 16-bit value point (zero point 0) and [`PV_LANES`] outputs, a key whose
/// probability is below `2^15` (an int16 lane) has its values read as four int16 pairs and
/// multiplied by `SMLAD` with `(p, 0)` and `(0, p)`: one instruction per MAC instead of a
/// load, a subtraction and a multiply-add. The same products, wrapping, so the same bits; any
/// other key (and every other target) takes the plain loop.
#[inline(always)]
fn pv_accumulate(
    probs: &[i32; MAX_ROWS],
    mask: u64,
    v: &[i16],
    (h, base, n): (usize, usize, usize),
    zp: i32,
    acc: &mut [i32; PV_LANES],
) {
    // x86-64 with AVX2: 8 outputs per key in one vector (the same wrapping products).
    #[cfg(agtrl_avx2)]
    if n == PV_LANES
        && let Some(isa) = crate::simd::x86::Avx2Fma::detect()
    {
        isa.pv8(probs, mask, v, (h, base, zp), acc);
        return;
    }
    #[cfg(agtrl_dsp)]
    let pairs = n == PV_LANES && zp == 0;
    for j in MaskBits::new(mask) {
        let Some(p) = probs.get(j) else {
            break;
        };
        if *p == 0 {
            continue;
        }
        #[cfg(agtrl_dsp)]
        if pairs && *p < PROB_ONE {
            let start = j * h + base;
            let Some(vj) = v
                .get(start..start + PV_LANES)
                .and_then(|s| <&[i16; PV_LANES]>::try_from(s).ok())
            else {
                continue;
            };
            let bytes: [[u8; 4]; PV_LANES / 2] = bytemuck::cast(*vj);
            let (plo, phi) = (*p as u32, (*p as u32) << 16);
            for (a, w) in acc.as_chunks_mut::<2>().0.iter_mut().zip(bytes) {
                let w = u32::from_le_bytes(w);
                a[0] = crate::quant::dsp::smlad(plo, w, a[0]);
                a[1] = crate::quant::dsp::smlad(phi, w, a[1]);
            }
            continue;
        }
        let vj = window(v, j * h + base, n);
        for (a, x) in acc.iter_mut().zip(vj) {
            let x = i32::from(*x) - zp;
            *a = a.wrapping_add(p * x);
        }
    }
}

/// Attention probabilities of one query row as Q15 integers: `probs[j] = round(p_j × 2^15)` for
/// allowed keys `j`, exactly `0` for blocked ones (entries `j >= rows` are left as they are). Softmax in f32 (max-subtracted, `libm::expf`,
/// keys in ascending order), or `1/n` for uniform attention.
fn attention_probs(
    mask: u64,
    rows: usize,
    uniform: bool,
    score: impl Fn(usize) -> f32,
    z: &mut [f32; MAX_ROWS],
    probs: &mut [i32; MAX_ROWS],
    probe: &mut impl FnMut(Phase),
) {
    // Only the first `rows` entries are read (here and by the caller's `p·v`).
    for p in probs.iter_mut().take(rows) {
        *p = 0;
    }
    let n = mask.count_ones();
    if n == 0 {
        return;
    }
    // Only the allowed keys are visited (their bits, in ascending order, as before).
    let mask = mask & row_mask(rows);
    if uniform {
        let p = (PROB_ONE + (n as i32) / 2) / n as i32;
        for j in MaskBits::new(mask) {
            if let Some(pj) = probs.get_mut(j) {
                *pj = p;
            }
        }
        return;
    }
    let mut max = f32::NEG_INFINITY;
    for j in MaskBits::new(mask) {
        if let Some(zj) = z.get_mut(j) {
            *zj = score(j);
            // `f32::max` without the libm call: the same result for every non-NaN score, and a
            // NaN score leaves `max` alone in both.
            if *zj > max {
                max = *zj;
            }
        }
    }
    probe(Phase::Softmax);
    // x86-64 with AVX2: libm's `expf` lane by lane (the same bits), the same sum and division.
    #[cfg(agtrl_avx2)]
    if let Some(isa) = crate::simd::x86::Avx2Fma::detect() {
        isa.softmax_q15_f32(z, (rows, max), mask, PROB_ONE as f32, probs);
        probe(Phase::Attention);
        return;
    }
    let mut sum = 0f32;
    for j in MaskBits::new(mask) {
        if let Some(zj) = z.get_mut(j) {
            *zj = libm::expf(*zj - max);
            sum += *zj;
        }
    }
    for j in MaskBits::new(mask) {
        if let (Some(pj), Some(zj)) = (probs.get_mut(j), z.get(j)) {
            // In [0, 2^15]: `round_to_i32` is `roundf` there.
            *pj = round_to_i32(zj / sum * PROB_ONE as f32);
        }
    }
    probe(Phase::Attention);
}

/// `y = LayerNorm(residual + deq(b)) * gain + bias` per row, in f32; written to `out_f32` (the
/// next residual) and quantized to the output point (the next matmul's input codes).
fn layer_norm_rows<const H: usize>(
    residual: &[[f32; H]],
    b: (&[i16], ActQuant),
    (gain, bias): (LeF32<'_>, LeF32<'_>),
    out: (&mut [[f32; H]], &mut [i16], ActQuant),
    rows: usize,
    h: usize,
    tmp: &mut [f32; H],
) {
    let (out_f32, out, a_out) = out;
    // Fast path: every buffer long enough and the parameters aligned (always, for a validated
    // model in an aligned buffer): plain slices, the same operations in the same order.
    let n = rows * h;
    if let (Some(g), Some(bs), Some(codes), Some(out), Some(res), Some(res_out), true) = (
        gain.as_f32s().and_then(|g| g.get(..h)),
        bias.as_f32s().and_then(|v| v.get(..h)),
        b.0.get(..n),
        out.get_mut(..n),
        residual.get(..rows),
        out_f32.get_mut(..rows),
        h <= H && h > 0,
    ) {
        let (scale, zp) = (b.1.scale, b.1.zero_point);
        // x86-64 with AVX2: the same operations in the same order, eight lanes at a time.
        #[cfg(agtrl_avx2)]
        if let Some(isa) = crate::simd::x86::Avx2Fma::detect()
            && isa.layer_norm_rows_q(
                res,
                (codes, (scale, zp)),
                (g, bs),
                (res_out, out),
                (a_out.scale, a_out.zero_point, a_out.qmin(), a_out.qmax()),
                (rows, h),
            )
        {
            return;
        }
        let rows_in = res.iter().zip(codes.chunks_exact(h));
        for ((row_in, codes), (row_out, out)) in
            rows_in.zip(res_out.iter_mut().zip(out.chunks_exact_mut(h)))
        {
            let mut mean = 0f32;
            for ((t, x), q) in tmp.iter_mut().zip(row_in).zip(codes) {
                *t = x + scale * (i32::from(*q) - zp) as f32;
                mean += *t;
            }
            mean /= h as f32;
            let mut var = 0f32;
            for t in tmp.iter().take(h) {
                let d = *t - mean;
                var += d * d;
            }
            var /= h as f32;
            let inv = 1.0 / libm::sqrtf(var + LN_EPS);
            let outs = row_out.iter_mut().zip(out.iter_mut());
            let rows = tmp.iter().zip(g).zip(bs).zip(outs);
            if a_out.zero_point == 0 && a_out.bits == BITS_16 {
                // The 16-bit point with zero point 0 (the exporter's default) spelled out, so
                // that its clamp is one `SSAT`: the same `quantize`.
                let a16 = ActQuant {
                    zero_point: 0,
                    bits: BITS_16,
                    ..a_out
                };
                for (((t, gc), bc), (slot, code)) in rows {
                    let y = (*t - mean) * inv * gc + bc;
                    *slot = y;
                    *code = a16.quantize(y) as i16;
                }
            } else {
                for (((t, gc), bc), (slot, code)) in rows {
                    let y = (*t - mean) * inv * gc + bc;
                    *slot = y;
                    *code = a_out.quantize(y) as i16;
                }
            }
        }
        return;
    }
    for r in 0..rows {
        let mut mean = 0f32;
        for (c, t) in tmp.iter_mut().enumerate().take(h) {
            *t = res_at(residual, r, c) + b.1.dequantize(i32::from(at(b.0, r * h + c)));
            mean += *t;
        }
        mean /= h as f32;
        let mut var = 0f32;
        for t in tmp.iter().take(h) {
            let d = *t - mean;
            var += d * d;
        }
        var /= h as f32;
        let inv = 1.0 / libm::sqrtf(var + LN_EPS);
        let row: &mut [f32] = out_f32.get_mut(r).map(|x| &mut x[..]).unwrap_or_default();
        for (c, t) in tmp.iter().enumerate().take(h) {
            let y = (*t - mean) * inv * gain.at(c) + bias.at(c);
            if let Some(slot) = row.get_mut(c) {
                *slot = y;
            }
            set(out, r * h + c, a_out.quantize(y) as i16);
        }
    }
}

/// The integer LayerNorm's output point `a` with shift `g`.
fn norm_out(a: ActQuant, g: i32) -> NormOut {
    NormOut {
        zero_point: a.zero_point,
        lo: a.qmin(),
        hi: a.qmax(),
        shift: g,
    }
}

/// `rows` rows of the integer LayerNorm ([`crate::quant::intnorm::layer_norm_row`]) of
/// `res + add` (codes, `h` per row) into `out`; `(gain, bias)` the I32 `G`, `B`.
fn layer_norm_rows_int(
    p: &NormQ,
    (res, add): (&[i16], &[i16]),
    (gain, bias): (LeI32s<'_>, LeI32s<'_>),
    o: NormOut,
    out: &mut [i16],
    (rows, h): (usize, usize),
    tmp: &mut [i32],
) {
    // x86-64 with AVX2, aligned parameters: the same integer steps, each row's two passes
    // on 8 lanes.
    #[cfg(agtrl_avx2)]
    if let (Some(g), Some(b), Some(isa)) = (
        gain.as_i32s(),
        bias.as_i32s(),
        crate::simd::x86::Avx2Fma::detect(),
    ) && isa.layer_norm_rows_int(p, (res, add), (g, b), o, out, (rows, h))
    {
        return;
    }
    let rows_io = res
        .chunks_exact(h.max(1))
        .zip(add.chunks_exact(h.max(1)))
        .zip(out.chunks_exact_mut(h.max(1)))
        .take(rows);
    // Aligned parameters (always, for a validated model in an aligned buffer): plain slices.
    // The `small` feature keeps only the general loop below (one copy of the row code).
    if let (false, Some(g), Some(b)) = (cfg!(feature = "small"), gain.as_i32s(), bias.as_i32s()) {
        for ((r, m), dst) in rows_io {
            let params = g.iter().copied().zip(b.iter().copied());
            layer_norm_row(p, (r, m), params, o, dst, tmp);
        }
        return;
    }
    for ((r, m), dst) in rows_io {
        let params = (0..h).map(|i| (gain.get(i), bias.get(i)));
        layer_norm_row(p, (r, m), params, o, dst, tmp);
    }
}

/// The int-norm scheme's attention probabilities of one query row: the allowed keys' int64
/// scores into the scratch's `scores` (`rows` entries), then the integer softmax
/// ([`softmax_q15`]) with `z` as its exponent scratch; blocked keys get exactly 0.
fn attention_probs_int(
    mask: u64,
    rows: usize,
    score: impl Fn(usize) -> i64,
    rq: Multiplier64,
    (scores, z): (&mut [i64], &mut [f32; MAX_ROWS]),
    probs: &mut [i32; MAX_ROWS],
    probe: &mut impl FnMut(Phase),
) {
    let exps: &mut [u32; MAX_ROWS] = bytemuck::cast_mut(z);
    for p in probs.iter_mut().take(rows) {
        *p = 0;
    }
    let mask = mask & row_mask(rows);
    if mask == 0 {
        return;
    }
    for j in MaskBits::new(mask) {
        if let Some(s) = scores.get_mut(j) {
            *s = score(j);
        }
    }
    probe(Phase::Softmax);
    softmax_q15(MaskBits::new(mask), scores, rq, exps, probs);
    probe(Phase::Attention);
}

#[inline]
fn res_at<const H: usize>(res: &[[f32; H]], r: usize, c: usize) -> f32 {
    res.get(r)
        .and_then(|row| row.get(c))
        .copied()
        .unwrap_or(0.0)
}

#[inline]
fn row_mask(rows: usize) -> u64 {
    if rows >= 64 {
        u64::MAX
    } else {
        (1u64 << rows) - 1
    }
}

/// `buf[start..start + len]`, empty when out of range.
#[inline]
fn window(buf: &[i16], start: usize, len: usize) -> &[i16] {
    buf.get(start..start.saturating_add(len)).unwrap_or(&[])
}

#[inline]
fn at(buf: &[i16], i: usize) -> i16 {
    buf.get(i).copied().unwrap_or(0)
}

#[inline]
fn set(buf: &mut [i16], i: usize, v: i16) {
    if let Some(slot) = buf.get_mut(i) {
        *slot = v;
    }
}

/// The parts of [`QModel::forward_probed`]'s pass, as its probe reports them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Phase {
    /// Input quantization and the embedding (int16 weights, int64 accumulators) with the f32
    /// residual.
    Embed,
    /// The int8-weight linear layers (in_proj / message, out_proj, linear1, linear2, head):
    /// the dense kernel, requantization and store.
    Dense,
    /// Attention scores `q·k` and the weighted values `p·v` (with their requantization).
    Attention,
    /// Softmax: `expf`, the sum and the Q15 probabilities (entered once per query row and
    /// head, from the attention).
    Softmax,
    /// LayerNorm (f32) and its requantization.
    Norm,
    /// After the head: the pass returns.
    Rest,
}
