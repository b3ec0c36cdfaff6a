#!/bin/bash
# Lichtblick connects (through the subprotocol proxy) to a `quadstep fly --live` started after the
# layout is imported, so the shot shows the climb. Needs scripts/serve.py running on :8080.
# usage: run_live_from_start.sh [OUT_PNG] [SECONDS_AFTER_CONNECT] [LAYOUT_JSON]
set -u
QS=${QS:-/tmp/fresh2}
OUT=${1:-/work/fox/shots/live.png}; WAIT=${2:-5}; LAYOUT=${3:-/work/main/docs/foxglove-layout.json}
cd /work/fox/scripts
UPSTREAM_WAIT=9 python3 subproto_proxy.py 8766 127.0.0.1:8765 > /work/fox/proxy.log 2>&1 &
PROXY=$!
export FLY_CMD="cd $QS && exec nice -n 15 ./target/release/quadstep fly --live 127.0.0.1:8765 --duration ${DUR:-60} ${FLY_EXTRA:-} --quiet --out /work/fox/run-live > /work/fox/live-fly.log 2>&1"
PANEL_ERRORS=${PANEL_ERRORS:-1} nice -n 15 node shot_live.js ws://127.0.0.1:8766 $OUT $WAIT $LAYOUT > ${OUT%.png}.log 2>&1
grep -v '^\[debug\]\|Renderer initialized' ${OUT%.png}.log | head -80
echo "### proxy log"; grep -v refused /work/fox/proxy.log; echo "(refused while no server: $(grep -c refused /work/fox/proxy.log))"
kill $PROXY
# wait for the flight to end (started by shot_live.js)
while pgrep -f "quadstep fly --live 127.0.0.1:8765" >/dev/null; do sleep 2; done
tail -12 /work/fox/live-fly.log
