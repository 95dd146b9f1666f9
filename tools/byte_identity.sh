#!/bin/bash
# Renders of the test scenes by two builds of fv, compared byte for byte (issue #15: the
# restructuring must not change renders). OLD and NEW are target/release directories; the new
# build renders with the old pipeline's image stage and full level (--warp 4ef --lod full), and
# both read the same .fvs files made by the OLD fv-prep.
#   git worktree add /tmp/fv-old 41341f5 && (cd /tmp/fv-old && cargo build --release --bins)
#   tools/byte_identity.sh /tmp/fv-old/target/release target/release
set -u
OLD=$(realpath "$1"); NEW=$(realpath "$2")
D=$(mktemp -d); trap 'rm -rf "$D"' EXIT; cd "$D"
"$OLD"/fv-synth marschner-lobb-ext -o ml.nrrd -q
"$OLD"/fv-synth bandlimited --dims 40,36,32 --seed 3 -o bl.nrrd -q
"$OLD"/fv-synth phantom --dims 96,96,80 -o ph.nrrd -q
for v in ml bl ph; do "$OLD"/fv-prep $v.nrrd -o $v.fvs -q; done
i=0; differ=0
while read -r vol args; do
  i=$((i+1))
  "$OLD"/fv-render $vol.fvs -o old_$i.png $args -q 2>old_$i.err; a=$?
  "$NEW"/fv-render $vol.fvs -o new_$i.png $args --warp 4ef --lod full -q 2>new_$i.err; b=$?
  if [ $a -ne 0 ] || [ $b -ne 0 ]; then echo "$i [$vol $args] exit old $a new $b"; differ=1; continue; fi
  if cmp -s old_$i.png new_$i.png; then r=identical; else r=DIFFERENT; differ=1; fi
  echo "$i [$vol $args] $r"
done <<'LIST'
ml --iso 0.5 --view-dir 1,1,1 --step 0.1 --zoom 10
ml --iso 0.5 --view-dir 0.3,0.5,-0.81 --zoom 3 --step 0.25
bl --view-dir 0.2,-0.3,-0.93 --zoom 4 --step 0.1
bl --view-dir 1,1,1.0001 --zoom 4 --shading on --step 0.5
ph --tf ct-bone --view-dir 0.4,1,0.3
ph --tf ct-skin --view-dir 0,1,0 --zoom 8 --size 128x128 --center 40,40,40
ph --tf ct-skin --view-dir 0,1,0 --zoom 8 --size 128x128 --center 40,40,40 --slice-eval chirp-z
ph --tf ct-bone --view-dir 0.4,1,0.3 --resample catmull-rom
ph --tf ct-bone --view-dir -1,0.2,0.1 --resample linear --zoom 2
bl --view-dir 0,0,-1 --resample cubic-4ef --iso 0.1
LIST
exit $differ
