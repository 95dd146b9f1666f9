#!/bin/bash
# Renders by two builds of fv-render, compared byte for byte (EXR with AOVs where the mode has
# them), for changes that must not change any output. OLD and NEW are target/release directories;
# both render the same .fvs files made by OLD's fv-synth and fv-prep: ρ_mlext, the CT head
# (../shared/data) and a 512³ phantom (K = x, y, z: the scratch-file path at --mem 256M and 200M,
# and in RAM at --mem 6G).
#   git worktree add /tmp/fv-old 5477927 && (cd /tmp/fv-old && cargo build --release --bins)
#   tools/same_renders.sh /tmp/fv-old/target/release target/release
set -u
OLD=$(realpath "$1"); NEW=$(realpath "$2"); DATA=$(realpath "$(dirname "$0")/../../shared/data")
D=$(mktemp -d); trap 'rm -rf "$D"' EXIT; cd "$D"
"$OLD"/fv-synth marschner-lobb-ext -o ml.nrrd -q && "$OLD"/fv-prep ml.nrrd -o ml.fvs -q
"$OLD"/fv-prep "$DATA"/ct-head/ct-head.nrrd -o ct.fvs -q
"$OLD"/fv-synth phantom --dims 512,512,512 --dtype u16 -o p512.nrrd -q
"$OLD"/fv-prep p512.nrrd -o p512.fvs --mem 1G -q && rm p512.nrrd
i=0; differ=0
while read -r vol args; do
  i=$((i+1))
  aov=""; case "$args" in *--iso*) aov="--aov normal,depth";; esac
  "$OLD"/fv-render $vol.fvs -o old_$i.exr $args $aov --scratch "$D" -q 2>old_$i.err; a=$?
  "$NEW"/fv-render $vol.fvs -o new_$i.exr $args $aov --scratch "$D" -q 2>new_$i.err; b=$?
  if [ $a -ne 0 ] || [ $b -ne 0 ]; then echo "$i [$vol $args] exit old $a new $b"; differ=1; continue; fi
  if cmp -s old_$i.exr new_$i.exr; then r=identical; else r=DIFFERENT; differ=1; fi
  echo "$i [$vol $args] $r"
done <<'LIST'
ml --iso 0.5 --view-dir 1,1,1 --step 0.1 --zoom 10
ml --iso 0.5 --view-dir 1,1,1 --step 0.1 --zoom 10 --warp 4ef
ml --view-dir 0.3,0.5,-0.81 --zoom 4 --perspective 40
ml --iso 0.5 --view-dir 0.3,0.5,-0.81 --zoom 3 --perspective 30 --up 0.4,1,0
ct --tf ct-skin --zoom 2 --eye 300,-200,150
ct --tf ct-bone --view-dir 1,0.6,0.4 --zoom 3
ct --iso 300 --view-dir 1,0.6,0.4 --zoom 1.5 --mem 64M
ct --tf ct-bone --view-dir 1,0.6,0.4 --zoom 6 --size 200x200
ct --tf ct-bone --view-dir 0,0,1 --resample catmull-rom --mem 64M
ct --tf ct-skin --view-dir 1,0.2,0.1 --warp 4ef --mem 48M
ct --tf ct-bone --view-dir 1,0.6,0.4 --zoom 0.3
p512 --view-dir 1,0.7,0.5 --step 1 --mem 256M
p512 --view-dir 0.2,0.1,1 --step 1.5 --mem 200M --shading off
p512 --view-dir 0.2,1,0.3 --step 1.5 --mem 200M --tf grey
p512 --view-dir 1,0.7,0.5 --step 1 --mem 6G
p512 --view-dir 0.2,0.1,1 --step 1.5 --mem 6G --shading off
p512 --view-dir 0.2,1,0.3 --step 1.5 --mem 6G --iso 30000
LIST
echo "$( [ $differ -eq 0 ] && echo 'all identical' || echo 'SOME DIFFER' ) ($i renders)"
exit $differ
