"""`granflow bench` of two source trees side by side (a refactor against its base).

    python tools/bench_ab.py BASE_TREE HEAD_TREE ROUNDS [--steps N]

ROUNDS rounds, base then head (head then base on odd rounds), each one
`python -m granflow.cli bench --grains 2000 --steps N --repeats 3 --json` in a fresh process
with PYTHONPATH set to the tree (e.g. a `git worktree add` of the base commit); prints each
side's grain-steps/s (the bench's median of its repeats) and the per-round ratio head/base,
with their medians.  On a shared machine quote the median ratio and its range."""
import json, os, statistics, subprocess, sys
base, head, rounds = sys.argv[1], sys.argv[2], int(sys.argv[3])
steps = sys.argv[sys.argv.index("--steps") + 1] if "--steps" in sys.argv else "20000"
py = sys.executable
args = ["-m", "granflow.cli", "bench", "--grains", "2000", "--steps", steps, "--repeats", "3",
        "--json"]
def one(tree):
    env = dict(os.environ, PYTHONPATH=tree)
    out = subprocess.run([py, *args], env=env, capture_output=True, text=True,
                         cwd=os.path.expanduser("~"), check=True).stdout
    d = json.loads(out.strip().splitlines()[-1])
    return float(d["grain_steps_per_s"])
rb, rh, ratio = [], [], []
for r in range(rounds):
    order = (base, head) if r % 2 == 0 else (head, base)
    got = {t: one(t) for t in order}
    rb.append(got[base]); rh.append(got[head]); ratio.append(got[head] / got[base])
    print(f"round {r}: base {got[base]:.4g}  head {got[head]:.4g}  head/base {ratio[-1]:.3f}", flush=True)
print(f"median base {statistics.median(rb):.4g}  head {statistics.median(rh):.4g}  "
      f"ratio median {statistics.median(ratio):.3f}  min {min(ratio):.3f}  max {max(ratio):.3f}")
