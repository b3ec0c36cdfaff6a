#!/usr/bin/env bash
# The live view's cost, side by side: real-time `quadstep fly` flights without `--live` and with it
# (a Foxglove viewer that is not ours, tests/foxglove_client.py, connected and subscribed to /truth
# and /tf), alternating, N pairs (default 3). Prints each run and the medians of each figure.
#   QUADSTEP_PYTHON  a python with `websockets` (CI's venv: target/ci-venv/bin/python)
set -euo pipefail
cd "$(dirname "$0")/.."
py="${QUADSTEP_PYTHON:-python3}"
pairs="${1:-3}"
cargo build --release -p bench --bin quadstep >&2
bin=target/release/quadstep
out="$(mktemp -d)"
for i in $(seq 1 "$pairs"); do
  for mode in off on; do
    d="$out/$mode-$i"
    if [ "$mode" = on ]; then
      port=$((20000 + RANDOM % 20000))
      "$bin" fly --quiet --json --out "$d" --live "127.0.0.1:$port" >"$d.json" &
      fly=$!
      # The viewer connects once the launcher listens (before the processes start their ticks).
      for _ in $(seq 1 400); do
        (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null && break
        sleep 0.025
      done
      "$py" tests/foxglove_client.py --url "ws://127.0.0.1:$port" --subscribe /truth,/tf --count 2000 \
        --timeout 30 >"$d.client" 2>&1 || echo "viewer of run $i: $(tail -1 "$d.client")" >&2
      wait "$fly" || echo "fly of run $i (live) exited $?" >&2
    else
      "$bin" fly --quiet --json --out "$d" >"$d.json" || echo "fly of run $i exited $?" >&2
    fi
  done
done
python3 - "$out" "$pairs" <<'EOF'
import json, statistics, sys
out, pairs = sys.argv[1], int(sys.argv[2])
rows = {"off": [], "on": []}
for mode in rows:
    for i in range(1, pairs + 1):
        r = json.load(open(f"{out}/{mode}-{i}.json"))
        lat = r["latency_ns"]
        rows[mode].append({
            "rtt_p50_us": lat["round_trip"]["p50"] / 1e3,
            "rtt_p99_us": lat["round_trip"]["p99"] / 1e3,
            "wake_p99_us": lat["wake_lateness"]["p99"] / 1e3,
            "misses": r["deadline_misses"],
            "alloc_in_loop": r["plant"]["allocations_in_loop"] - r["plant"]["loans_in_loop"],
        })
keys = list(rows["off"][0])
print("run        " + "".join(f"{k:>15}" for k in keys))
for mode in rows:
    for i, x in enumerate(rows[mode], 1):
        print(f"{mode:<4}{i:<7}" + "".join(f"{x[k]:>15.1f}" for k in keys))
med = {m: {k: statistics.median(x[k] for x in rows[m]) for k in keys} for m in rows}
for m in rows:
    print(f"median {m:<4}" + "".join(f"{med[m][k]:>15.1f}" for k in keys))
print("on / off   " + "".join(f"{(med['on'][k] / med['off'][k] if med['off'][k] else float('nan')):>15.2f}" for k in keys))
print(f"run folders: {out}")
EOF
