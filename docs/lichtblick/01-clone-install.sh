#!/bin/bash
# Clone Lichtblick from the local mirror, neutralise the LFS-only yarn plugins, point yarn at npmjs, install.
set -euo pipefail
. /work/fox/scripts/env.sh
mkdir -p /work/fox/bin
corepack enable --install-directory /work/fox/bin
if [ ! -d /work/fox/lichtblick ]; then
  git clone -q /work/.mirror/Lichtblick-Suite+lichtblick/repo /work/fox/lichtblick
fi
cd /work/fox/lichtblick
# .yarn/plugins/*.cjs are Git LFS pointers in the mirror (no LFS objects): drop the plugins block.
python3 - <<'PY'
import re
s=open('.yarnrc.yml').read()
s=re.sub(r'plugins:\n(  .*\n)+\n?','',s)
if 'npmRegistryServer' not in s:
    s+='\nnpmRegistryServer: "https://registry.npmjs.org"\n'
open('.yarnrc.yml','w').write(s)
PY
nice -n 15 yarn install 2>&1 | tee /work/fox/install.log
