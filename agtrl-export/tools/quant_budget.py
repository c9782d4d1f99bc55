"""Error budget of the agtrl int8-weight network by fake quantization (numpy, float32).

usage: python3 quant_budget.py MODEL.safetensors CALIB.json EVAL.json
(needs numpy and safetensors). Mirrors agtrl_core::quant::model::forward (f32 residual
stream, LayerNorm and softmax in f32, Q15 attention probabilities) but switches each
quantization site on its own: weights (f32, int8 or int16 per output channel, rounded to
nearest or with GPTQ), each activation point (f32, 8-bit affine, 16-bit symmetric). Prints
greedy agreement with the f32 network and max / mean |dQ| on EVAL for each configuration
(docs/DEPLOY.md, "int8-weight format v2"). Calibration ranges: min/max over CALIB.
Fake quantization rounds in float; the bit-exact numbers come from `agtrl-export compare`.
"""
import json, sys
import numpy as np
from safetensors.numpy import load_file

def load_samples(p):
    d = json.load(open(p))
    s = d["samples"] if isinstance(d, dict) else d
    obs = np.array([x["obs"] for x in s], dtype=np.float32)
    allow = np.array([x["allow"] for x in s], dtype=bool)
    av = np.array([x.get("available") or [True] * 5 for x in s], dtype=bool)
    return obs, allow, av

POINTS = ["query", "key", "value", "context", "mix", "norm1", "ffn_hidden", "ffn_out", "norm2"]

def ln(x, g, b):
    m = x.mean(-1, keepdims=True, dtype=np.float32)
    v = ((x - m) ** 2).mean(-1, keepdims=True, dtype=np.float32)
    return ((x - m) / np.sqrt(v + 1e-5) * g + b).astype(np.float32)

class Net:
    def __init__(self, sd):
        self.sd = {k: v.astype(np.float32) for k, v in sd.items()}
        self.L = max(int(k.split(".")[1]) for k in sd if k.startswith("layers.")) + 1
        self.H = sd["embed.weight"].shape[0]
        self.heads = 4

    def forward(self, obs, allow, qa=None, wq=None, rec=None, only_row0=True):
        """qa(name, x) -> x fake-quantized at activation point `name`; wq(name) -> weight."""
        sd = self.sd
        qa = qa or (lambda n, x: x)
        W = (lambda n: wq(n)) if wq else (lambda n: sd[n])
        def point(n, x):
            if rec is not None:
                rec.setdefault(n, []).append(x)
            return qa(n, x)
        H, nh = self.H, self.heads
        dh = H // nh
        x_in = point("input", obs)
        r = np.maximum(x_in @ W("embed.weight").T + sd["embed.bias"], 0).astype(np.float32)
        x = point("embed", r)
        for l in range(self.L):
            p = f"layers.{l}."
            w = W(p + "self_attn.in_proj_weight"); b = sd[p + "self_attn.in_proj_bias"]
            qkv = x @ w.T + b
            q = point(p + "query", qkv[..., :H]); k = point(p + "key", qkv[..., H:2 * H]); v = point(p + "value", qkv[..., 2 * H:])
            B, R, _ = q.shape
            qh = q.reshape(B, R, nh, dh).transpose(0, 2, 1, 3)
            kh = k.reshape(B, R, nh, dh).transpose(0, 2, 1, 3)
            vh = v.reshape(B, R, nh, dh).transpose(0, 2, 1, 3)
            z = qh @ kh.transpose(0, 1, 3, 2) / np.float32(np.sqrt(dh))
            z = np.where(allow[:, None], z, -np.inf)
            z = z - z.max(-1, keepdims=True)
            e = np.exp(z)
            pr = e / e.sum(-1, keepdims=True)
            if qa is not None and getattr(qa, "q15", False):
                pr = np.round(pr * 32768) / 32768
            ctx = (pr @ vh).transpose(0, 2, 1, 3).reshape(B, R, H)
            ctx = point(p + "context", ctx.astype(np.float32))
            mix = ctx @ W(p + "self_attn.out_proj.weight").T + sd[p + "self_attn.out_proj.bias"]
            mix = point(p + "mix", mix.astype(np.float32))
            n1 = ln(r + mix, sd[p + "norm1.weight"], sd[p + "norm1.bias"])
            n1q = point(p + "norm1", n1)
            hdn = np.maximum(n1q @ W(p + "linear1.weight").T + sd[p + "linear1.bias"], 0)
            hdn = point(p + "ffn_hidden", hdn.astype(np.float32))
            fo = hdn @ W(p + "linear2.weight").T + sd[p + "linear2.bias"]
            fo = point(p + "ffn_out", fo.astype(np.float32))
            r = ln(n1 + fo, sd[p + "norm2.weight"], sd[p + "norm2.bias"])
            x = point(p + "norm2", r)
        return (x[:, 0] @ W("head.weight").T + sd["head.bias"]).astype(np.float32)

def wq_int8(sd, names=None):
    cache = {}
    def f(n):
        if names is not None and n not in names:
            return sd[n]
        if n not in cache:
            w = sd[n]
            s = np.abs(w).max(1, keepdims=True) / 127
            s[s == 0] = 1
            cache[n] = (np.clip(np.round(w / s), -127, 127) * s).astype(np.float32)
        return cache[n]
    return f

def affine8(lo, hi):
    lo, hi = min(lo, 0.0), max(hi, 0.0)
    s = (hi - lo) / 255 or 1 / 255
    zp = np.clip(np.round(-128 - lo / s), -128, 127)
    return lambda x: ((np.clip(np.round(x / s) + zp, -128, 127) - zp) * s).astype(np.float32)

def sym(absmax, bits):
    qmax = 2 ** (bits - 1) - 1
    s = np.where(absmax > 0, absmax / qmax, 1.0).astype(np.float32)
    return lambda x: (np.clip(np.round(x / s), -qmax, qmax) * s).astype(np.float32)

def greedy(q, av):
    return np.where(av, q, -np.inf).argmax(-1)


def gptq(w, X, qmax, damp=0.01):
    W = w.astype(np.float64).copy()
    s = np.abs(w).max(1) / qmax
    s[s == 0] = 1
    H = X.T.astype(np.float64) @ X.astype(np.float64)
    H += (damp * np.mean(np.diag(H)) + 1e-9) * np.eye(H.shape[0])
    U = np.linalg.cholesky(np.linalg.inv(H)).T
    Q = np.zeros_like(W)
    for i in range(W.shape[1]):
        q = np.clip(np.round(W[:, i] / s), -qmax, qmax) * s
        Q[:, i] = q
        W[:, i + 1:] -= np.outer((W[:, i] - q) / U[i, i], U[i, i + 1:])
    return Q.astype(np.float32)


def main():
    sd = load_file(sys.argv[1])
    net = Net(sd)
    cobs, callow, _ = load_samples(sys.argv[2])
    eobs, eallow, eav = load_samples(sys.argv[3])
    rec = {}
    net.forward(cobs, callow, rec=rec)
    ranges = {n: np.concatenate([a.reshape(-1, a.shape[-1]) for a in v]) for n, v in rec.items()}
    q_ref = net.forward(eobs, eallow)
    g_ref = greedy(q_ref, eav)
    names = list(ranges)
    inputs = {"embed.weight": "input", "head.weight": f"layers.{net.L - 1}.norm2"}
    for l in range(net.L):
        p = f"layers.{l}."
        inputs[p + "self_attn.in_proj_weight"] = "embed" if l == 0 else f"layers.{l - 1}.norm2"
        inputs[p + "self_attn.out_proj.weight"] = p + "context"
        inputs[p + "linear1.weight"] = p + "norm1"
        inputs[p + "linear2.weight"] = p + "ffn_hidden"
    weights = list(inputs)

    def acts(spec):
        fns = {}
        for n in names:
            m = spec.get(n, spec.get("*", "f32"))
            v = ranges[n]
            if m == "i8":
                fns[n] = affine8(float(v.min()), float(v.max()))
            elif m == "i16":
                fns[n] = sym(np.float32(np.abs(v).max()), 16)
        qa = lambda n, x: fns[n](x) if n in fns else x
        qa.q15 = True
        return qa

    cache = {}
    def wts(bits, rounding="rtn"):
        """bits: weight name -> 8 / 16 / None (f32); '*' = default."""
        def f(n):
            b = bits.get(n, bits.get("*", 8))
            if b is None:
                return net.sd[n]
            key = (n, b, rounding)
            if key not in cache:
                qmax = 2 ** (b - 1) - 1
                w = net.sd[n]
                if rounding == "gptq":
                    cache[key] = gptq(w, ranges[inputs[n]], qmax)
                else:
                    s = np.abs(w).max(1, keepdims=True) / qmax
                    s[s == 0] = 1
                    cache[key] = (np.clip(np.round(w / s), -qmax, qmax) * s).astype(np.float32)
            return cache[key]
        return f

    def run(label, spec, w):
        q = net.forward(eobs, eallow, qa=acts(spec), wq=w)
        g = greedy(q, eav)
        d = np.abs(q - q_ref)
        print(f"| {label} | {100 * (g == g_ref).mean():.2f} % | {d.max():.4f} | {d.mean():.4f} |", flush=True)

    F32W = {"*": None}
    print(f"{len(eobs)} evaluation observations, {len(cobs)} calibration observations")
    print("| configuration | greedy agreement | max abs dQ | mean abs dQ |\n|---|---:|---:|---:|")
    run("int8 weights (nearest), f32 activations", {}, wts({}))
    for n in weights:
        run(f"only {n} int8 (nearest)", {}, wts({"*": None, n: 8}))
    run("int8 weights except embed (nearest)", {}, wts({"embed.weight": None}))
    run("8-bit input only", {"input": "i8"}, wts(F32W))
    run("16-bit input only", {"input": "i16"}, wts(F32W))
    for n in names[1:]:
        run(f"only {n} 8-bit", {n: "i8"}, wts(F32W))
    run("format v1 scheme: 8-bit everywhere, int8 weights (nearest)", {"*": "i8"}, wts({}))
    run("8-bit points, 16-bit input, int8 weights (nearest)", {"*": "i8", "input": "i16"}, wts({}))
    run("16-bit points, int8 weights (nearest)", {"*": "i16"}, wts({}))
    run("16-bit points, int8 weights + int16 embed (nearest)", {"*": "i16"}, wts({"embed.weight": 16}))
    run("f32 activations, int8 weights (GPTQ)", {}, wts({}, "gptq"))
    run("f32 activations, int8 weights + int16 embed (GPTQ)", {}, wts({"embed.weight": 16}, "gptq"))
    run("format v2 default: 16-bit points, int8 + int16 embed (GPTQ)", {"*": "i16"}, wts({"embed.weight": 16}, "gptq"))
    run("8-bit points, int8 + int16 embed (GPTQ)", {"*": "i8"}, wts({"embed.weight": 16}, "gptq"))


if __name__ == "__main__":
    main()
