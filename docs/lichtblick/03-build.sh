#!/bin/bash
# Build Lichtblick's web app (production). Output: /work/fox/lichtblick/web/.webpack
# Local build tweaks (scripts/lichtblick-build.patch): env switches to skip the parallel type check
# (ForkTsChecker) and source maps, to spare the shared 2-core VM. They do not change the app's code.
set -euo pipefail
. /work/fox/scripts/env.sh
cd /work/fox/lichtblick
git apply --check /work/fox/scripts/lichtblick-build.patch 2>/dev/null && git apply /work/fox/scripts/lichtblick-build.patch || true
export NODE_OPTIONS=--max-old-space-size=8192 FOX_NO_TYPECHECK=1 FOX_NO_SOURCEMAP=1
time nice -n 15 yarn web:build:prod 2>&1 | tr '\r' '\n' | grep -v '^\s*$' | tee /work/fox/build.log | grep -v '^\[webpack\.Progress\]' | tail -50
ls web/.webpack | wc -l; ls web/.webpack/index.html
