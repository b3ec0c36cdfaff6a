#!/bin/bash
# 1) Lichtblick straight to quadstep's live server (expected to fail: subprotocol), 2) through the proxy.
# Needs scripts/serve.py running on :8080. QS = a built quadstep tree.
set -u
QS=${QS:-/tmp/fresh2}
cd /work/fox/scripts
(cd $QS && exec nice -n 15 ./target/release/quadstep fly --live 127.0.0.1:8765 --duration ${DUR:-150} --quiet --out /work/fox/run-live) > /work/fox/live-fly.log 2>&1 &
FLY=$!
python3 subproto_proxy.py 8766 127.0.0.1:8765 > /work/fox/proxy.log 2>&1 &
PROXY=$!
sleep 3
if [ "${DIRECT:-1}" = 1 ]; then
echo "### direct ws://127.0.0.1:8765"
nice -n 15 node shot_live.js ws://127.0.0.1:8765 /work/fox/shots/live-direct.png 12 > /work/fox/shot_live_direct.log 2>&1
grep -v '^\[debug\]' /work/fox/shot_live_direct.log | head -60
fi
echo "### through the proxy ws://127.0.0.1:8766"
PANEL_ERRORS=1 nice -n 15 node shot_live.js ws://127.0.0.1:8766 ${LIVE_OUT:-/work/fox/shots/live.png} 25 ${LAYOUT:-/work/main/docs/foxglove-layout.json} > /work/fox/shot_live.log 2>&1
grep -v '^\[debug\]' /work/fox/shot_live.log | head -150
echo "### proxy log"; cat /work/fox/proxy.log
kill $PROXY
wait $FLY; echo "fly exit $?"; tail -12 /work/fox/live-fly.log
