#!/usr/bin/env bash
# Side-by-side speed comparison with the Python peer (../shared/peers/python): one constrained
# optimal PID design, the 38-design sweep, and the MPC closed loop on the linearised CSTR, each
# run by the peer and by loopstudio on this machine in one go, with the ratios.
#
#   bash benches/compare-peer.sh [PEER_DIR]
#
# The peer's Python environment is made under target/peer-venv (never in the source tree) from
# its requirements.txt; without python3 the script says so and exits 0. CI does not run it.
set -euo pipefail
cd "$(dirname "$0")/.."
PEER=${1:-../shared/peers/python}
if ! command -v python3 >/dev/null; then
  echo "compare-peer: python3 not found, skipping the peer comparison"; exit 0
fi
if [ ! -f "$PEER/pid_opt.py" ]; then
  echo "compare-peer: no peer at $PEER (give its folder as the first argument), skipping"; exit 0
fi
VENV=target/peer-venv
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q -r "$PEER/requirements.txt"
fi
PY=$(cd "$VENV/bin" && pwd)/python
cargo build --release -q
LS=$(pwd)/target/release/loopstudio
now() { date +%s.%N; }
secs() { python3 -c "print(f'{$2 - $1:.3f}')"; }

echo "== one constrained optimal PID: exp(-s)/(s+1), load ISE, Ms <= 1.6, N = 10"
t0=$(now); (cd "$PEER" && "$PY" pid_opt.py --num 1 --den "1 1" --delay 1 --msmax 1.6 | tail -1 > /tmp/peer-pid.json); t1=$(now)
peer_pid=$(python3 -c "import json; print(json.load(open('/tmp/peer-pid.json'))['time_s']['total'])")
t2=$(now); "$LS" design --plant "exp(-s)/(s+1)" --objective ise --disturbance load --constraint "ms<=1.6" --json > /tmp/ls-pid.json; t3=$(now)
ours_pid=$(python3 -c "import json; print(json.load(open('/tmp/ls-pid.json'))['solve_time_s'])")
echo "peer in-process ${peer_pid} s (whole process $(secs "$t0" "$t1") s); loopstudio in-process ${ours_pid} s (whole process $(secs "$t2" "$t3") s)"
python3 -c "print(f'ratio in-process: {float(\"$peer_pid\") / float(\"$ours_pid\"):.0f}x')"

echo "== the 38-design sweep, 2 workers"
t0=$(now); (cd "$PEER" && "$PY" sweep.py --procs 2 --csv /tmp/peer-sweep.csv > /dev/null); t1=$(now)
t2=$(now); "$LS" run problems/peer-sweep.toml --threads 2 --out target/peer-sweep > /dev/null 2>&1 || true; t3=$(now)
ps=$(secs "$t0" "$t1"); os=$(secs "$t2" "$t3")
echo "peer ${ps} s wall; loopstudio ${os} s wall"
python3 -c "print(f'ratio: {$ps / $os:.0f}x')"

echo "== MPC on the linearised CSTR, N = 30, 1000 steps"
(cd "$PEER" && "$PY" mpc_qp.py | tail -1 > /tmp/peer-mpc.json)
python3 - <<'PY'
import json
v = json.load(open('/tmp/peer-mpc.json'))
for name in ("osqp", "clarabel"):
    r = v.get(name)
    if isinstance(r, dict):
        print(f"peer {name}: {r['per_step_us']:.0f} us/step, closed-loop cost {r['closed_loop_cost']:.8f}")
PY
echo "loopstudio: cargo bench --bench loopstudio -- mpc/cstr-n30 (criterion prints the time of one closed-loop step)"
cargo bench --bench loopstudio -- mpc/cstr-n30 2>/dev/null | grep -E "^mpc/|time:" || true
