#!/bin/bash
# Lichtblick connects STRAIGHT to `quadstep fly --live 127.0.0.1:8765` (no subproto_proxy.py):
# quadstep's own front (live/src/server.rs, `compat`) now answers the subprotocol foxglove.websocket.v1.
# MODE=after (default): Lichtblick first, flight started after the layout import (Lichtblick retries every few s).
# MODE=before: flight started first, Lichtblick opened once the launcher prints "live view on ws://".
# Needs scripts/serve.py running on :8080.
# usage: run_live_direct.sh [OUT_PNG] [SECONDS_AFTER_CONNECT] [LAYOUT_JSON]
set -u
QS=${QS:-/work/main}; BIN=${BIN:-./target/release/quadstep}   # BIN relative to QS or absolute
OUT=${1:-/work/fox/shots/live-direct-front.png}; WAIT=${2:-8}; LAYOUT=${3:-/work/main/docs/foxglove-layout.json}
RUN=${RUN:-/work/fox/run-live-direct}; FLYLOG=${FLYLOG:-/work/fox/live-direct-fly.log}
cd /work/fox/scripts
FLY="cd $QS && exec nice -n 15 $BIN fly --live 127.0.0.1:8765 --duration ${DUR:-40} ${FLY_EXTRA:-} --quiet --out $RUN > $FLYLOG 2>&1"
echo "fly: $FLY"
if [ "${MODE:-after}" = before ]; then
  bash -c "$FLY" & FLYPID=$!
  for i in $(seq 1 60); do grep -q "live view on ws://" $FLYLOG 2>/dev/null && break; sleep 0.5; done
  grep "live view" $FLYLOG
  PANEL_ERRORS=${PANEL_ERRORS:-1} nice -n 15 node shot_live_direct.js ws://127.0.0.1:8765 $OUT $WAIT $LAYOUT > ${OUT%.png}.log 2>&1
else
  export FLY_CMD="$FLY"
  PANEL_ERRORS=${PANEL_ERRORS:-1} nice -n 15 node shot_live_direct.js ws://127.0.0.1:8765 $OUT $WAIT $LAYOUT > ${OUT%.png}.log 2>&1
fi
grep -v '^\[debug\]\|Renderer initialized' ${OUT%.png}.log | head -120
# wait for the flight to end (started above or by shot_live_direct.js)
while pgrep -f "fly --live 127.0.0.1:8765 --duration ${DUR:-40}" >/dev/null; do sleep 2; done
echo "### fly log"; tail -15 $FLYLOG
