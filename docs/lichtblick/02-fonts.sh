#!/bin/bash
# The mirror holds Git LFS pointers instead of Lichtblick's woff2 fonts. The Plot worker awaits
# FontFace("IBM Plex Mono").load(), so put real fonts there (same families, from npm: @ibm/plex-mono, inter-ui).
set -euo pipefail
mkdir -p /work/fox/fonts && cd /work/fox/fonts
[ -f ibm-plex-mono-1.1.0.tgz ] || npm pack @ibm/plex-mono@1.1.0 inter-ui@4.1.1
for f in ibm-plex-mono-1.1.0 inter-ui-4.1.1; do mkdir -p $f; tar xzf $f.tgz -C $f; done
A=/work/fox/lichtblick/packages/suite-base/src/styles/assets
P=/work/fox/fonts/ibm-plex-mono-1.1.0/package/fonts/complete/woff2
I=/work/fox/fonts/inter-ui-4.1.1/package/web
cp $P/IBMPlexMono-Regular.woff2 $A/PlexMono.woff2
cp $P/IBMPlexMono-Italic.woff2 $A/PlexMono-Italic.woff2
cp $P/IBMPlexMono-Bold.woff2 $A/PlexMono-Bold.woff2
cp $P/IBMPlexMono-BoldItalic.woff2 $A/PlexMono-BoldItalic.woff2
for w in Regular Italic Medium MediumItalic SemiBold SemiBoldItalic; do cp $I/Inter-$w.woff2 $A/Inter-$w.woff2; done
head -c 4 $A/PlexMono.woff2 | od -c | head -1
