#!/usr/bin/env bash
# The companion computer's position-loop gains compared under the paper's disturbances: 10 s
# real-time hovers at 1 m with position loop + Betaflight 4.6.0 SITL, one flight per variant per
# round, interleaved round by round in one run (this machine is shared and noisy). A variant is a
# comma-separated list of `[position_loop]` settings, or `default` (none). Without variants it
# flies the four sets of docs/betaflight.md's table: the first version's PD on the last reading
# (old,last), the same on the mean of the readings (old), the default gains on the last reading
# (average_readings=false), and the default. Prints one row per flight and the medians per variant:
# RMSE per axis (the plant's truth), the largest tilt, the plant's deadline misses and failsafe
# entries; and each variant's median RMSE over the first variant's.
#
#   bash bench/betaflight-gains.sh [ROUNDS [VARIANT...]]
#   bash bench/betaflight-gains.sh 3 default ki_xy=0 kp_xy=6,kd_xy=4,ki_xy=2
#   DISTURBANCE=false bash bench/betaflight-gains.sh ...   (the paper's noise alone)
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-3}
disturbance=${DISTURBANCE:-true}
[[ $disturbance == true || $disturbance == false ]] || { echo "DISTURBANCE must be true or false, got $disturbance" >&2; exit 2; }
shift || true
variants=("$@")
old=kp_xy=3,kd_xy=2.8,ki_xy=0,kp_z=6,kd_z=4,ki_z=2
[[ ${#variants[@]} -gt 0 ]] || variants=("$old,average_readings=false" "$old" average_readings=false default)
cargo build --release --quiet -p bench --bin quadstep
.ci/betaflight-sitl >/dev/null
work=$(mktemp -d /tmp/quadstep-bf-gains.XXXXXX)
for r in $(seq 1 "$rounds"); do for v in $(seq 0 $((${#variants[@]} - 1))); do
  sets=()
  IFS=, read -ra kvs <<<"${variants[$v]}"
  for kv in "${kvs[@]}"; do [[ $kv == default ]] || sets+=(--set "position_loop.$kv"); done
  d="$work/v$v-r$r"
  target/release/quadstep fly --vehicle quad --controller betaflight --duration 10 --set quad_trajectory.kind=hover \
    --set quad_trajectory.psi=0 --set disturbance.enabled="$disturbance" "${sets[@]}" --out "$d" --quiet --json \
    >/dev/null 2>"$d.err" || true
done; done
python3 - "$work" "$rounds" "${variants[@]}" <<'PY'
import json, os, statistics, sys
work, rounds, variants = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
print("| position_loop | round | x-RMSE [m] | y-RMSE [m] | z-RMSE [m] | max tilt [°] | deadline misses | plant failsafe entries |")
print("|---|---|---|---|---|---|---|---|")
runs = {v: [] for v in range(len(variants))}
for r in range(1, rounds + 1):
    for v, name in enumerate(variants):
        d = f"{work}/v{v}-r{r}"
        if not os.path.exists(d + "/plant.json"):
            print(f"| {name} | {r} | (no plant.json: see {d}.err) | | | | | |")
            continue
        p = json.load(open(d + "/plant.json")); m = p["metrics"]
        runs[v].append(m)
        print(f"| {name} | {r} | {m['rmse_x']:.4f} | {m['rmse_y']:.4f} | {m['rmse_z']:.4f} | {m['max_abs_theta_deg']:.1f} | "
              f"{p['deadline_misses']} of {p['ticks']} | {p.get('failsafe_entries', '?')} |")
med = {v: {k: statistics.median(m[k] for m in runs[v]) for k in ("rmse_x", "rmse_y", "rmse_z", "max_abs_theta_deg")}
       for v in runs if runs[v]}
for v, name in enumerate(variants):
    if v in med:
        m = med[v]
        print(f"| {name} | median of {len(runs[v])} | {m['rmse_x']:.4f} | {m['rmse_y']:.4f} | {m['rmse_z']:.4f} | "
              f"{m['max_abs_theta_deg']:.1f} | | |")
if 0 in med:
    for v, name in enumerate(variants[1:], 1):
        if v in med:
            print(f"{name} over {variants[0]}: x {med[v]['rmse_x'] / med[0]['rmse_x']:.2f}, "
                  f"y {med[v]['rmse_y'] / med[0]['rmse_y']:.2f}, z {med[v]['rmse_z'] / med[0]['rmse_z']:.2f}")
PY
echo "runs in $work"
