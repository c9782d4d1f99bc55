"""PyTorch side of `cargo bench -p agtrl-suite --bench compare`.

Reads a JSON job from stdin (the network config, the state_dict as name -> {shape, values},
`batches`: a list of {obs [B, R, D], allow [B, R, R], q [B, A]} with agtrl-core's Q values),
builds the normative reference `agtrl-core/fixtures/agtrl_reference.py`'s AgtrlPolicy on one
thread, checks its Q values against agtrl-core's, and times eager and TorchScript
(`torch.jit.trace`) forwards. Prints one JSON object: per batch size the median seconds per
forward call of each, and the max |Q_torch - Q_core|. A torch without `torch.jit.trace`
(TorchScript is gone from recent releases) gets `torchscript_s: null` and the reason in
`torchscript_skip`.
"""
import json
import os
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "agtrl-core", "fixtures"))
from agtrl_reference import AgtrlPolicy  # noqa: E402


def median_seconds(f, runs, warmup=20):
    for _ in range(warmup):
        f()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main():
    torch.set_num_threads(1)
    job = json.load(sys.stdin)
    c = job["config"]
    model = AgtrlPolicy(c["feat_dim"], c["hidden"], c["heads"], c["layers"], c["ffn"],
                        c["n_actions"])
    state = {k: torch.tensor(v["values"], dtype=torch.float32).reshape(v["shape"])
             for k, v in job["tensors"].items()}
    model.load_state_dict(state)
    model.eval()
    out = {"torch": torch.__version__, "threads": torch.get_num_threads(), "batches": []}
    with torch.inference_mode():
        for b in job["batches"]:
            obs = torch.tensor(b["obs"], dtype=torch.float32)
            allow = torch.tensor(b["allow"], dtype=torch.bool)
            q_core = torch.tensor(b["q"], dtype=torch.float32)
            diff = (model(obs, allow) - q_core).abs().max().item()
            runs = int(b["runs"])
            eager = median_seconds(lambda: model(obs, allow), runs)
            row = {"batch": obs.shape[0], "eager_s": eager, "torchscript_s": None,
                   "max_diff": diff}
            if hasattr(torch.jit, "trace"):
                traced = torch.jit.trace(model, (obs, allow), check_trace=False)
                traced = torch.jit.optimize_for_inference(torch.jit.freeze(traced.eval()))
                diff_ts = (traced(obs, allow) - q_core).abs().max().item()
                row["torchscript_s"] = median_seconds(lambda: traced(obs, allow), runs)
                row["max_diff"] = max(diff, diff_ts)
            else:
                row["torchscript_skip"] = (f"torch {torch.__version__} has no torch.jit.trace "
                                           "(TorchScript removed)")
            out["batches"].append(row)
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
