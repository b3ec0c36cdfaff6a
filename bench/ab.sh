#!/usr/bin/env bash
# Before and after, side by side in one run: builds quadstep at two commits and flies both, one
# build after the other in every round, so that this shared VM's moods fall on both alike.
# Each round flies, per build (old first in odd rounds, new first in even ones):
#   - `quadstep fly --duration 5` (real time, the deadline wait, both sides SCHED_FIFO);
#   - `quadstep fly --pace free --wait spin --ticks 20000 --set realtime.sched_fifo=false`.
# Prints one row per flight, then the medians per build and the new/old ratio of each median.
#
#   bash bench/ab.sh OLD [NEW [ROUNDS]]      (NEW defaults to the work tree as it is, ROUNDS to 5)
#   bash bench/ab.sh a59282d 11f09d4 7
#
# The builds are copied to target/ab/<name>/quadstep (a flight's processes are its own binary).
# An old commit is checked out in a git worktree under target/ab/src-<commit> and built with this
# repository's target/ (the crates.io dependencies are shared; only our crates rebuild).
set -euo pipefail
cd "$(dirname "$0")/.."
[[ $# -ge 1 ]] || { echo "usage: bash bench/ab.sh OLD [NEW [ROUNDS]]" >&2; exit 2; }
old=$1 new=${2:-worktree} rounds=${3:-5}
[[ $rounds =~ ^[1-9][0-9]*$ ]] || { echo "ROUNDS must be a whole number from 1, got $rounds" >&2; exit 2; }
root=$PWD
# Cargo names our crates' artifacts without their path, and judges them fresh by the files their
# last build read: a build of another checkout into the same target/ leaves the work tree's build
# "fresh" with the other checkout's code (seen: both copies the old one). So each other checkout
# lives only while it is built, and its removal makes the next build read its own files again.
checkout=
# A checkout left by a failed build would make the next build of the work tree read its files.
cleanup() { if [[ -n $checkout ]]; then git worktree remove --force "$checkout" 2>/dev/null || true; git worktree prune; fi; }
trap cleanup EXIT
build() { # build REF NAME: the quadstep binary of REF (or of the work tree) as target/ab/NAME/quadstep
  local ref=$1 name=$2 src=$PWD sha=
  if [[ $ref != worktree ]]; then
    sha=$(git rev-parse --verify --quiet "$ref^{commit}") || { echo "not a commit: $ref" >&2; exit 2; }
    src=$root/target/ab/src-$sha
    # One left by an earlier run that was killed: remove it first.
    git worktree remove --force "$src" 2>/dev/null || rm -rf "$src"
    git worktree prune
    checkout=$src
    git worktree add --detach --quiet "$src" "$sha"
  fi
  (cd "$src" && CARGO_TARGET_DIR=$root/target cargo build --release --quiet -p bench --bin quadstep)
  mkdir -p "target/ab/$name"
  cp "target/release/quadstep" "target/ab/$name/quadstep"
  if [[ -n $sha ]]; then
    git worktree remove --force "$src"
    checkout=
  fi
}
build "$old" old
build "$new" new
# Leave target/release/quadstep as the work tree's.
[[ $new == worktree ]] || cargo build --release --quiet -p bench --bin quadstep
if cmp -s target/ab/old/quadstep target/ab/new/quadstep; then
  echo "note: the two builds are the same binary (an A/A run: the figures show this machine's noise)" >&2
fi
work=$(mktemp -d /tmp/quadstep-ab.XXXXXX)
# ABBA: old first in odd rounds, new first in even ones, so that neither always flies second.
for r in $(seq 1 "$rounds"); do
  order="old new"
  (( r % 2 == 0 )) && order="new old"
  for b in $order; do
  bin=target/ab/$b/quadstep
  "$bin" fly --duration 5 --out "$work/$b-rt-$r" --quiet --json >"$work/$b-rt-$r.json" 2>"$work/$b-rt-$r.err" || true
  "$bin" fly --pace free --wait spin --ticks 20000 --set realtime.sched_fifo=false --out "$work/$b-free-$r" --quiet \
    --json >"$work/$b-free-$r.json" 2>"$work/$b-free-$r.err" || true
  done
done
python3 - "$work" "$rounds" "$old" "$new" <<'PY'
import json, os, statistics, sys
work, rounds, old, new = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
def figures(kind, r):
    l = r["latency_ns"]
    f = {"round trip p50 [ns]": l["round_trip"]["p50"], "round trip p99 [ns]": l["round_trip"]["p99"],
         "compute p50 [ns]": l["compute"]["p50"], "compute p99 [ns]": l["compute"]["p99"],
         "peak RSS plant [KiB]": r["plant"]["peak_rss_kib"], "peak RSS ctrl [KiB]": r["ctrl"]["peak_rss_kib"]}
    if kind == "rt":
        f.update({"deadline misses": r["deadline_misses"], "CPU share plant": r["plant"]["cpu_share"],
                  "CPU share ctrl": r["ctrl"]["cpu_share"]})
    else:
        f["ticks/s"] = r["ticks_per_s"]
    return f
runs = {}
print(f"builds: old = {old}, new = {new}; {rounds} rounds, old first in odd rounds, new first in even ones")
for kind, title in (("rt", "real time, 5 s, deadline wait"), ("free", "free pace, spin, 20 000 ticks")):
    print(f"\n{title}")
    for r in range(1, rounds + 1):
        for b in ("old", "new"):
            p = f"{work}/{b}-{kind}-{r}.json"
            try:
                f = figures(kind, json.load(open(p)))
            except (OSError, ValueError, KeyError) as e:
                print(f"  round {r} {b}: no report ({e}; see {p[:-5]}.err)")
                continue
            runs.setdefault((kind, b), []).append(f)
            print(f"  round {r} {b}: " + ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in f.items()))
    print(f"  {'median':<24} {'old':>12} {'new':>12} {'new/old':>8}   (min–max old; new)")
    for k in (runs.get((kind, "old")) or [{}])[0]:
        o = [f[k] for f in runs.get((kind, "old"), [])]
        n = [f[k] for f in runs.get((kind, "new"), [])]
        if not o or not n:
            continue
        mo, mn = statistics.median(o), statistics.median(n)
        ratio = f"{mn / mo:.2f}" if mo else "-"
        print(f"  {k:<24} {mo:>12.4g} {mn:>12.4g} {ratio:>8}   ({min(o):.4g}–{max(o):.4g}; {min(n):.4g}–{max(n):.4g})")
print(f"\nflights: {work}")
missing = [f"{k} {b}" for k in ("rt", "free") for b in ("old", "new") if not runs.get((k, b))]
if missing:
    print(f"no report at all for: {', '.join(missing)}", file=sys.stderr)
    sys.exit(1)
PY
