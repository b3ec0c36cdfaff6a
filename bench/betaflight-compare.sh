#!/usr/bin/env bash
# The same quad flights flown two ways, one after the other in one run: AIBC-6 on the companion
# computer alone, and the companion computer's position loop above Betaflight 4.6.0 SITL
# (`quadstep fly --controller betaflight`). Real-time flights, the paper's noise on, the
# disturbances off, psi_d = 0: a 10 s hover at 1 m, the 10 s 5th-order step [0,0,1] -> [1,1,2],
# 10 s of the default helix, and the 26 s mission on the ground (take off to [0,0,1], step to
# [1,1,2], land; quad.ground on for both controllers).
# Prints one Markdown row per flight: RMSE per axis (the plant's truth), the largest tilt, the
# plant's deadline misses, the controller's compute (for Betaflight: a state packet out to its
# motor packet back), the flight stack's latency (Sample published -> motor packet, Betaflight's
# only) and the plant's round trip p50/p99, CPU share plant/controller and the firmware's own
# (betaflight.json), and for the mission the plant's touchdown speed.
#
#   bash bench/betaflight-compare.sh
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet -p bench --bin quadstep
.ci/betaflight-sitl >/dev/null
work=$(mktemp -d /tmp/quadstep-bf-compare.XXXXXX)
echo "| trajectory | controller | x-RMSE [m] | y-RMSE [m] | z-RMSE [m] | max tilt [°] | deadline misses | compute p50/p99 [µs] | flight stack p50/p99 [µs] | round trip p50/p99 [µs] | CPU plant/ctrl | firmware CPU | touchdown [m/s] |"
echo "|---|---|---|---|---|---|---|---|---|---|---|---|---|"
for traj in hover step helix mission; do for c in aibc betaflight; do
  d="$work/$traj-$c"
  secs=10; [[ $traj == mission ]] && secs=26
  target/release/quadstep fly --vehicle quad --controller "$c" --duration "$secs" --set quad_trajectory.kind="$traj" \
    --set quad.ground=true --set quad_trajectory.psi=0 --set disturbance.enabled=false --out "$d" --quiet --json \
    >/dev/null 2>"$d.err" || true
  python3 - "$d" "$traj" "$c" <<'PY'
import json, os, sys
d, traj, c = sys.argv[1:]
if not os.path.exists(d + "/plant.json"):
    print(f"| {traj} | {c} | (no plant.json: see {d}.err) | | | | | | | | | | |")
    sys.exit(0)
p = json.load(open(d + "/plant.json")); k = json.load(open(d + "/ctrl.json")); m = p["metrics"]
bf = json.load(open(d + "/betaflight.json")) if os.path.exists(d + "/betaflight.json") else {}
fw = bf.get("sitl_cpu_share")
us = lambda h, q: f"{h[q] / 1e3:.1f}"
fs = bf.get("flight_stack_ns")
fs = f"{us(fs, 'p50')} / {us(fs, 'p99')}" if fs else "—"
g = p.get("ground") or {}
td = f"{g['last_touchdown_mps']:.2f}" if traj == "mission" and g.get("touchdowns") else "—"
print(f"| {traj} | {c} | {m['rmse_x']:.4f} | {m['rmse_y']:.4f} | {m['rmse_z']:.4f} | {m['max_abs_theta_deg']:.1f} | "
      f"{p['deadline_misses']} of {p['ticks']} | {us(k['compute'], 'p50')} / {us(k['compute'], 'p99')} | {fs} | "
      f"{us(p['round_trip'], 'p50')} / {us(p['round_trip'], 'p99')} | {p['cpu_share']:.2f} / {k['cpu_share']:.2f} | "
      f"{'—' if fw is None else f'{fw:.2f}'} | {td} |")
PY
done; done
echo "runs in $work"
