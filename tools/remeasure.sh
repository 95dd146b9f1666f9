#!/bin/bash
# Re-measures every benchmark figure of README.md and docs/*.md that no test asserts (issue #13:
# "no figure that does not come from the final commit"), with the commands the docs state.
#
#   tools/remeasure.sh BIN OUT [BLOCK ...]
#
# BIN: target/release of the commit to measure (cargo build --release --all-targets at that commit);
# OUT: a new or empty directory on a disk with ≥ 30 GiB free (the 1024³ input, .fvs and scratch).
# Run it from the repository checked out at that commit (the commit is `git rev-parse HEAD`; the
# blocks `tests` and `benches` run cargo there, `fvbench` runs fv-bench there so that results.json
# names it). Root is needed to drop the page cache (as the docs' measurements did) and for memcap.
#
# Blocks (default: all but `identity`, in this order), with their time on a quiet 2-core machine
# estimated from the docs' own figures:
#   machine     uname, CPU, memory, disk write/read of 2 GiB with dd          ~0.3 min
#   prep1024    fv-synth 1024³ u16; fv-prep --mem 1G and --mem 256M         ~3.5 min
#   prep256     fv-prep of the 256³ phantom at --mem 64M                     ~0.1 min
#   render1024  fv-render of p1024.fvs at --mem 512M and 2G (scratch)         ~4 min
#   stdscene    the thesis's standard scene: 4ef and exact ×3, perf stat ×3  ~1 min
#   zoomwin     512³, 256² window at zoom 1 and 8, six pictures × 3          ~4.2 min
#   lod         512³ under memcap: zoom 1 ×3, zoom 0.25 ×3, --lod full ×1    ~3.5 min
#   realdata    FORMATS.md 'Measured': the MRI and the CT at --mem 128M ×3   ~0.3 min
#   mpi         BENCHMARKS 'Scaling out' (needs MPI_BIN, a --features mpi build; else skipped) ~5.5 min
#   benches     cargo bench: window2d, composite, points, slice2d, fft_rates ~4 min
#   tests       deterministic figures the tests print (cargo test … --nocapture) ~1.5 min
#   fvbench     fv-bench --suite full (then --summarize --update-doc if UPDATE_DOC=1) ~4.5 min
#   images      FORMATS.md's pictures of the CT and the MRI, into OUT/img   ~0.3 min
#   identity    tools/byte_identity.sh OLD BIN (needs OLD=target/release of 41341f5) ~0.5 min
#                                                                      total ≈ 32 min (+ identity)
# Environment: SMALL=1 shrinks every size (1024³ → 64³, 512³ → 48³, 256³ → 32³, zoom 10 → 2) and
# skips benches/tests/identity, to test the script in a minute; RUNS=N overrides every "3 runs";
# MPI_BIN=dir; OLD=dir; DATA=dir (default ../shared/data); MEMCAP=path (default
# ../shared/tools/memcap); UPDATE_DOC=1; LIST=1 prints the commands only; KEEP=1 keeps the .fvs files.
#
# Output: OUT/remeasure.log (also on stdout), tab-separated, one record a line:
#   meta    KEY          VALUE
#   uptime  BLOCK        before|after    `uptime` output
#   fig     SECTION      FIGURE          VALUE        COMMAND
#   fail    SECTION      FIGURE          rc=N         COMMAND
# Raw outputs (GNU time, stderr, print-plan) are kept in OUT/raw/.
set -u
if [ $# -lt 2 ]; then sed -n '2,40p' "$0" | sed 's/^# \{0,1\}//'; exit 2; fi
BIN=$(realpath "$1"); OUT=$(realpath -m "$2"); shift 2
BLOCKS=${*:-machine prep1024 prep256 render1024 stdscene zoomwin lod realdata mpi benches tests fvbench images}
REPO=$(git rev-parse --show-toplevel 2>/dev/null || pwd)
DATA=$(realpath -m "${DATA:-$REPO/../shared/data}")
MEMCAP=${MEMCAP:-$REPO/../shared/tools/memcap}
SMALL=${SMALL:-0}; LIST=${LIST:-0}
for b in fv-synth fv-prep fv-render; do [ -x "$BIN/$b" ] || { echo "remeasure: $BIN/$b missing" >&2; exit 2; }; done
mkdir -p "$OUT/raw" || exit 2
LOG=$OUT/remeasure.log
W=$OUT/work; mkdir -p "$W"; cd "$W" || exit 2
export PATH="$BIN:$PATH"    # the docs' commands name the binaries bare

if [ "$SMALL" = 1 ]; then N1024=64; N512=48; N256=32; ZSTD=2; STEPSTD=0.5; RUNS=${RUNS:-2}
else N1024=1024; N512=512; N256=256; ZSTD=10; STEPSTD=0.1; RUNS=${RUNS:-3}; fi
# the 512³ windows' centre (300,260,250) scaled to the volume
CEN=$(awk -v n=$N512 'BEGIN{printf "%g,%g,%g", 300*n/512, 260*n/512, 250*n/512}')

rec() { local IFS=$'\t'; echo "$*" | tee -a "$LOG"; }
fig() { rec fig "$@"; }                               # section figure value command
up() { rec uptime "$1" "$2" "$(uptime)"; }
drop() { sync; echo 3 > /proc/sys/vm/drop_caches 2>/dev/null || rec meta warning "could not drop the page cache"; }
median() { printf '%s\n' "$@" | sort -g | awk '{a[NR]=$1} END{if(NR%2) print a[(NR+1)/2]; else print (a[NR/2]+a[NR/2+1])/2}'; }
range() { printf '%s\n' "$@" | sort -g | awk 'NR==1{lo=$1} {hi=$1} END{print lo "–" hi}'; }
tv() { sed -n "s/^[[:space:]]*$2: //p" "$1" | head -1; }          # a field of /usr/bin/time -v's output
secs() { awk -F: '{s=0; for(i=1;i<=NF;i++) s=s*60+$i; print s}' <<<"$1"; }   # h:mm:ss.ss → s
kb2() { awk -v k="$1" 'BEGIN{printf "%d kB = %.1f MiB", k, k/1024}'; }
# the fv-render report line: K stage, bytes read, slices, composited, warp
rline() { grep -h '^fv-render: .*K stage' "$1" | head -1; }
rpart() { rline "$1" | sed -n "$2"; }
kst() { rpart "$1" 's/.*K stage \([0-9.]*\)s.*/\1/p'; }
kread() { rpart "$1" 's/.*K stage [0-9.]*s (\([^ ]*\) read).*/\1/p'; }
sst() { rpart "$1" 's/.*slices \([0-9.]*\)s.*/\1/p'; }
comp() { rpart "$1" 's/.*(\([0-9]*\) composited.*/\1/p'; }
wst() { rpart "$1" 's/.*warp \([0-9.]*\)s.*/\1/p'; }

# run NAME CMD...: under /usr/bin/time -v; raw/NAME.time and raw/NAME.err; returns the command's rc
run() {
  local n=$1; shift
  if [ "$LIST" = 1 ]; then echo "  $*"; return 0; fi
  /usr/bin/time -v -o "$OUT/raw/$n.time" "$@" 2> "$OUT/raw/$n.err" > "$OUT/raw/$n.out" < /dev/null; local rc=$?
  [ $rc = 0 ] || rec fail "$n" "exit" "rc=$rc" "$*"
  return $rc
}
rss() { tv "$OUT/raw/$1.time" 'Maximum resident set size (kbytes)'; }
wall() { secs "$(tv "$OUT/raw/$1.time" 'Elapsed (wall clock) time (h:mm:ss or m:ss)')"; }
usr() { tv "$OUT/raw/$1.time" 'User time (seconds)'; }
sys() { tv "$OUT/raw/$1.time" 'System time (seconds)'; }
fsin() { awk -v b="$(tv "$OUT/raw/$1.time" 'File system inputs')" 'BEGIN{printf "%.2f GB (%d blocks)", b*512/1e9, b}'; }
fsout() { awk -v b="$(tv "$OUT/raw/$1.time" 'File system outputs')" 'BEGIN{printf "%.2f GB (%d blocks)", b*512/1e9, b}'; }
size() { stat -c %s "$1" 2>/dev/null | awk '{printf "%d B = %.2f GB = %.1f MiB", $1, $1/1e9, $1/1048576}'; }
plan() { local n=$1; shift; [ "$LIST" = 1 ] && { echo "  $*"; return; }; "$@" > "$OUT/raw/$n.plan" 2>&1; }
planjson() { python3 -c "import json,sys; d=json.load(open(sys.argv[1])); d=d[0] if isinstance(d,list) else d; print(d.get(sys.argv[2]))" "$OUT/raw/$1.plan" "$2" 2>/dev/null; }
block() { B=$1; [ "$LIST" = 1 ] && echo "== $1" || up "$1" before; }
endblock() { [ "$LIST" = 1 ] || up "$B" after; }

[ "$LIST" = 1 ] || {
  : > "$LOG"
  rec meta commit "$(git -C "$REPO" rev-parse HEAD 2>/dev/null)"
  rec meta dirty "$(git -C "$REPO" status --porcelain --untracked-files=no 2>/dev/null | wc -l) tracked files differ"
  rec meta bin "$BIN ($(stat -c %y "$BIN/fv-render" | cut -c1-19))"
  rec meta small "$SMALL"; rec meta runs "$RUNS"; rec meta start "$(date -u +%FT%TZ)"
}

for blk in $BLOCKS; do
case $blk in

machine)
  block machine
  [ "$LIST" = 1 ] && { echo "  uname -a; /proc/cpuinfo; /proc/meminfo; dd 2 GiB"; continue; }
  fig machine uname "$(uname -a)" "uname -a"
  fig machine cpu "$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ //') × $(nproc); flags: $(grep -m1 -o 'avx512f\|avx2' /proc/cpuinfo | head -1)" "/proc/cpuinfo"
  fig machine memory "$(grep MemTotal /proc/meminfo | awk '{print $2 " kB"}')" "/proc/meminfo"
  fig machine read_ahead_kb "$(cat /sys/block/*/queue/read_ahead_kb 2>/dev/null | head -1)" "cat /sys/block/vda/queue/read_ahead_kb"
  n=$([ "$SMALL" = 1 ] && echo 64 || echo 2048)
  drop; t0=$(date +%s.%N); dd if=/dev/zero of=dd.tmp bs=1M count=$n conv=fsync status=none; t1=$(date +%s.%N)
  drop; dd if=dd.tmp of=/dev/null bs=1M status=none; t2=$(date +%s.%N); rm -f dd.tmp
  fig machine disk_write "$(awk -v a=$t0 -v b=$t1 -v n=$n 'BEGIN{printf "%.2f GB/s", n*1048576/(b-a)/1e9}')" "dd if=/dev/zero of=dd.tmp bs=1M count=$n conv=fsync"
  fig machine disk_read "$(awk -v a=$t1 -v b=$t2 -v n=$n 'BEGIN{printf "%.2f GB/s", n*1048576/(b-a)/1e9}')" "dd if=dd.tmp of=/dev/null bs=1M (caches dropped)"
  endblock ;;

prep1024)
  # BENCHMARKS '## fv-prep: memory and time against the budget'; README fv-prep's 0.99 GiB / 249 MiB
  block prep1024; S="fv-prep: memory and time"; N=$N1024
  c="fv-synth phantom --dims $N,$N,$N --dtype u16 -o p1024.nrrd"
  drop; run synth1024 fv-synth phantom --dims $N,$N,$N --dtype u16 -o p1024.nrrd && [ "$LIST" = 0 ] && {
    fig "$S" "fv-synth input size" "$(size p1024.nrrd)" "$c"
    fig "$S" "fv-synth wall" "$(wall synth1024) s" "$c"; fig "$S" "fv-synth peak RSS" "$(kb2 "$(rss synth1024)")" "/usr/bin/time -v $c"; }
  plan prep1024 fv-prep p1024.nrrd -o p1024.fvs --mem 1G --print-plan
  [ "$LIST" = 0 ] && fig "$S" "plan --mem 1G" "$(grep -E 'stored|memory|I/O' "$OUT/raw/prep1024.plan" | tr -s ' ' | paste -sd';')" "fv-prep p1024.nrrd -o p1024.fvs --mem 1G --print-plan"
  for m in 1G 256M; do
    c="fv-prep p1024.nrrd -o p1024.fvs --mem $m -q"
    drop; run prep1024_$m fv-prep p1024.nrrd -o p1024.fvs --mem $m -q && [ "$LIST" = 0 ] && {
      fig "$S" "--mem $m peak RSS" "$(kb2 "$(rss prep1024_$m)")" "/usr/bin/time -v $c"
      fig "$S" "--mem $m wall" "$(wall prep1024_$m) s" "$c"
      fig "$S" "--mem $m user/system CPU" "$(usr prep1024_$m) s / $(sys prep1024_$m) s" "$c"
      fig "$S" "--mem $m read" "$(fsin prep1024_$m)" "$c (GNU time file system inputs)"
      fig "$S" "--mem $m written" "$(fsout prep1024_$m)" "$c (GNU time file system outputs)"; }
  done
  [ "$LIST" = 0 ] && fig "$S" ".fvs size" "$(size p1024.fvs)" "stat -c %s p1024.fvs"
  rm -f p1024.nrrd; endblock ;;

prep256)
  # BENCHMARKS: 256³ with --mem 64M (the docs' ignored harness measures the same prep in process)
  block prep256; S="fv-prep: memory and time"; N=$N256
  run synth256 fv-synth phantom --dims $N,$N,$N --dtype u16 -o p256.nrrd -q
  c="fv-prep p256.nrrd -o p64M.fvs --mem 64M -q"
  drop; run prep256_64M fv-prep p256.nrrd -o p64M.fvs --mem 64M -q && [ "$LIST" = 0 ] && {
    fig "$S" "256³ --mem 64M peak RSS" "$(kb2 "$(rss prep256_64M)")" "/usr/bin/time -v $c"
    fig "$S" "256³ --mem 64M wall" "$(wall prep256_64M) s" "$c"; }
  rm -f p64M.fvs; endblock ;;

render1024)
  # BENCHMARKS '## fv-render: 1024³ frames within a budget'
  block render1024; S="fv-render: 1024³ frames"
  [ -f p1024.fvs ] || [ "$LIST" = 1 ] || { rec fail "$S" "input" "p1024.fvs missing (run prep1024 first)" ""; endblock; continue; }
  mkdir -p scratch
  for m in 512M 2G; do
    plan r1024_$m fv-render p1024.fvs --print-plan --json --view-dir 1,0.7,0.5 --step 1 --mem $m --scratch scratch
    plan r1024_${m}_txt fv-render p1024.fvs --print-plan --view-dir 1,0.7,0.5 --step 1 --mem $m --scratch scratch
    [ "$LIST" = 0 ] && {
      fig "$S" "--mem $m plan" "$(grep -E '^K:|slice store|peak|^camera: ortho' "$OUT/raw/r1024_${m}_txt.plan" | tr -s ' ' | paste -sd';')" "fv-render p1024.fvs --print-plan --view-dir 1,0.7,0.5 --step 1 --mem $m"
      fig "$S" "--mem $m predicted K-stage read" "$(planjson r1024_$m bytes_read) B" "fv-render p1024.fvs --print-plan --json … --mem $m"; }
    o=r$(echo $m | tr -d M).png; [ $m = 2G ] && o=r2G.png
    c="fv-render p1024.fvs -o $o --view-dir 1,0.7,0.5 --step 1 --mem $m --scratch scratch"
    drop; run r1024_run_$m fv-render p1024.fvs -o $o --view-dir 1,0.7,0.5 --step 1 --mem $m --scratch scratch && [ "$LIST" = 0 ] && {
      e=$OUT/raw/r1024_run_$m.err
      fig "$S" "--mem $m peak RSS" "$(kb2 "$(rss r1024_run_$m)")" "/usr/bin/time -v $c"
      fig "$S" "--mem $m wall" "$(wall r1024_run_$m) s" "$c"
      fig "$S" "--mem $m user/system CPU" "$(usr r1024_run_$m) s / $(sys r1024_run_$m) s" "$c"
      fig "$S" "--mem $m K stage / slices / warp" "$(kst "$e") s / $(sst "$e") s / $(wst "$e") s" "$c (report line)"
      fig "$S" "--mem $m slices composited" "$(comp "$e")" "$c"
      fig "$S" "--mem $m K-stage bytes read (measured)" "$(kread "$e")" "$c (report line)"
      fig "$S" "--mem $m read / written" "$(fsin r1024_run_$m) / $(fsout r1024_run_$m)" "$c (GNU time)"; }
  done
  rm -rf scratch; endblock ;;

stdscene)
  # BENCHMARKS '## fv-render: the thesis's standard scene' and 'The exact image on the standard scene'
  block stdscene; S="standard scene"
  run synthml fv-synth marschner-lobb-ext -o ml.nrrd -q && run prepml fv-prep ml.nrrd -o ml.fvs -q
  for w in 4ef exact; do
    plan std_$w fv-render ml.fvs -o std.png --print-plan --iso 0.5 --view-dir 1,1,1 --step $STEPSTD --zoom $ZSTD --warp $w
    [ "$LIST" = 0 ] && fig "$S" "--warp $w plan" "$(grep -E '^stored|^K:|^slice|peak' "$OUT/raw/std_$w.plan" | tr -s ' ' | paste -sd';')" "fv-render ml.fvs -o std.png --print-plan --iso 0.5 --view-dir 1,1,1 --step $STEPSTD --zoom $ZSTD --warp $w"
    ws=(); us=(); ms=(); ks=(); ss=(); wa=()
    c="/usr/bin/time -f \"%e %U %M\" fv-render ml.fvs -o std.png --iso 0.5 --view-dir 1,1,1 --step $STEPSTD --zoom $ZSTD --warp $w"
    for r in $(seq $RUNS); do
      [ "$LIST" = 1 ] && { echo "  $c"; break; }
      /usr/bin/time -f "%e %U %M" -o "$OUT/raw/std_${w}_$r.time" fv-render ml.fvs -o std.png --iso 0.5 --view-dir 1,1,1 --step $STEPSTD --zoom $ZSTD --warp $w 2> "$OUT/raw/std_${w}_$r.err" < /dev/null || rec fail "$S" "run" "rc=$?" "$c"
      read -r a b m < "$OUT/raw/std_${w}_$r.time"; ws+=($a); us+=($b); ms+=($m)
      e=$OUT/raw/std_${w}_$r.err; ks+=($(kst "$e")); ss+=($(sst "$e")); wa+=($(wst "$e"))
      fig "$S" "--warp $w run $r: wall, user, peak RSS kB, K stage, slices, warp" "${a} s, ${b} s, ${m} kB, $(kst "$e") s, $(sst "$e") s, $(wst "$e") s" "$c"
    done
    [ "$LIST" = 0 ] && fig "$S" "--warp $w median wall / user" "$(median "${ws[@]}") s / $(median "${us[@]}") s" "$c (median of $RUNS)"
  done
  # single-thread CPU time, alternating the two image stages
  declare -A pc=()
  for r in $(seq $RUNS); do for w in exact 4ef; do
    c="perf stat -e task-clock fv-render ml.fvs -o x.png --iso 0.5 --view-dir 1,1,1 --step $STEPSTD --zoom $ZSTD --threads 1 -q --warp $w"
    [ "$LIST" = 1 ] && { echo "  $c"; continue; }
    perf stat -x, -o "$OUT/raw/perf_${w}_$r.txt" -e task-clock fv-render ml.fvs -o x.png --iso 0.5 --view-dir 1,1,1 --step $STEPSTD --zoom $ZSTD --threads 1 -q --warp $w 2>/dev/null < /dev/null || rec fail "$S" "perf" "rc=$?" "$c"
    v=$(awk -F, '/task-clock/{printf "%.3f", $1/1000}' "$OUT/raw/perf_${w}_$r.txt")
    pc[$w]="${pc[$w]:-} $v"; fig "$S" "--warp $w --threads 1 CPU time run $r" "$v s" "$c"
  done; [ "$LIST" = 1 ] && break; done
  [ "$LIST" = 0 ] && { me=$(median ${pc[exact]}); m4=$(median ${pc[4ef]})
    fig "$S" "--threads 1 CPU time median exact / 4ef" "$me s / $m4 s = $(awk -v a=$me -v b=$m4 'BEGIN{printf "%.2f×", a/b}')" "perf stat -e task-clock … --threads 1 -q --warp exact|4ef (median of $RUNS, alternating)"; }
  endblock ;;

zoomwin)
  # BENCHMARKS 'Zoomed windows' (a --warp 4ef feature: --slice-eval chooses the 4EF path's slice evaluation)
  block zoomwin; S="zoomed windows"; N=$N512
  run synth512 fv-synth phantom --dims $N,$N,$N -o p512.nrrd -q && run prep512 fv-prep p512.nrrd -o p512.fvs -q
  [ "$LIST" = 0 ] && fig "$S" "p512.fvs size" "$(size p512.fvs)" "fv-synth phantom --dims $N -o p512.nrrd && fv-prep p512.nrrd -o p512.fvs"
  base="--warp 4ef --size 256x256 --view-dir 1,0.7,0.5 --center $CEN"
  for z in 1 8; do
    plan zw_plan_$z fv-render p512.fvs -o w.png --print-plan $base --zoom $z
    [ "$LIST" = 0 ] && fig "$S" "plan zoom $z" "$(grep -E '^K:|slice evaluation|intermediate|window|chirp|zero|peak' "$OUT/raw/zw_plan_$z.plan" | tr -s ' ' | paste -sd';')" "fv-render p512.fvs -o w.png --print-plan $base --zoom $z"
  done
  plan zw_read fv-render p512.fvs --print-plan --json --view-dir 1,0.7,0.5
  [ "$LIST" = 0 ] && fig "$S" "whole oblique view: predicted K-stage read / file" "$(planjson zw_read bytes_read) B / $(stat -c %s p512.fvs) B" "fv-render p512.fvs --print-plan --json --view-dir 1,0.7,0.5"
  [ "$LIST" = 0 ] && cat p512.fvs > /dev/null          # page cache warm, as the docs' medians
  i=0
  while read -r z extra; do
    i=$((i+1)); ws=(); ks=(); ss=(); cs=(); rs=()
    c="fv-render p512.fvs -o w.png $base --zoom $z $extra"
    for r in $(seq $RUNS); do
      run zw_${i}_$r fv-render p512.fvs -o w.png $base --zoom $z $extra || continue
      [ "$LIST" = 1 ] && break
      e=$OUT/raw/zw_${i}_$r.err; ws+=($(wall zw_${i}_$r)); ks+=($(kst "$e")); ss+=($(sst "$e")); cs+=($(comp "$e")); rs+=($(rss zw_${i}_$r))
    done
    [ "$LIST" = 0 ] && fig "$S" "zoom $z ${extra:-(auto, DVR)}: composited, K stage, slice stage, wall (medians of $RUNS), peak RSS max" \
      "$(median "${cs[@]}"), $(median "${ks[@]}") s, $(median "${ss[@]}") s, $(median "${ws[@]}") s, $(printf '%s\n' "${rs[@]}" | sort -g | tail -1) kB" "$c"
  done <<'LIST_'
1 --iso 100000
8 --iso 100000
8 --iso 100000 --slice-eval zero-pad
1
8
8 --slice-eval zero-pad
LIST_
  rm -f p512.nrrd; endblock ;;

lod)
  # BENCHMARKS '## LOD'. The docs' file: fv-synth phantom --dims 512 -q -o ph512.nrrd; fv-prep ph512.nrrd
  # -o ph512.fvs --mem 1G -q — the same command as zoomwin's p512.fvs (--mem 1G is the default): reused.
  block lod; S="LOD"; N=$N512
  [ -f p512.fvs ] || { run synth512 fv-synth phantom --dims $N,$N,$N -q -o ph512.nrrd && run prepph fv-prep ph512.nrrd -o p512.fvs --mem 1G -q; rm -f ph512.nrrd; }
  ln -sf p512.fvs ph512.fvs
  [ -x "$MEMCAP" ] || [ "$LIST" = 1 ] || rec fail "$S" memcap "missing: $MEMCAP" ""
  for z in 1 0.25; do
    plan lod_$z fv-render ph512.fvs --print-plan --view-dir 1,0.7,0.5 --step 1 --zoom $z --mem 1G
    plan lodj_$z fv-render ph512.fvs --print-plan --json --view-dir 1,0.7,0.5 --step 1 --zoom $z --mem 1G
    [ "$LIST" = 0 ] && { fig "$S" "plan zoom $z" "$(grep -Ei 'level|kept|coarse|^K:|^slice|store|peak|bytes read' "$OUT/raw/lod_$z.plan" | tr -s ' ' | paste -sd';')" "fv-render ph512.fvs --print-plan --view-dir 1,0.7,0.5 --step 1 --zoom $z --mem 1G"
      fig "$S" "zoom $z predicted bytes read / file" "$(planjson lodj_$z bytes_read) B / $(stat -L -c %s ph512.fvs) B" "fv-render ph512.fvs --print-plan --json … --zoom $z --mem 1G"; }
  done
  while read -r z runs extra; do
    [ "$runs" = R ] && runs=$RUNS; ws=(); us=(); ks=(); ss=(); i=z${z}${extra// /}
    o=$([ "$z" = 1 ] && echo z1.png || echo z025.png)
    c="../shared/tools/memcap 1.1G fv-render ph512.fvs -o $o --view-dir 1,0.7,0.5 --step 1 --zoom $z --mem 1G $extra"
    for r in $(seq $runs); do
      [ "$LIST" = 1 ] && { echo "  $c"; break; }
      "$MEMCAP" 1.1G fv-render ph512.fvs -o $o --view-dir 1,0.7,0.5 --step 1 --zoom $z --mem 1G $extra 2> "$OUT/raw/lod_${i}_$r.err" < /dev/null || rec fail "$S" "zoom $z $extra" "rc=$?" "$c"
      e=$OUT/raw/lod_${i}_$r.err; mc=$(grep '^memcap:' "$e")
      w=$(sed -n 's/.* wall=\([^ ]*\).*/\1/p' <<<"$mc"); ws+=($(secs "$w")); us+=($(sed -n 's/.* user=\([0-9.]*\)s.*/\1/p' <<<"$mc"))
      ks+=($(kst "$e")); ss+=($(sst "$e"))
      fig "$S" "zoom $z $extra run $r: image, K stage, slices, tile bytes read, memcap" "$(rline "$e" | sed -n 's/.*(\([0-9]*x[0-9]*\)).*/\1/p'), $(kst "$e") s, $(sst "$e") s, $(kread "$e"), ${mc#memcap: }" "$c"
    done
    [ "$LIST" = 0 ] && fig "$S" "zoom $z $extra: wall runs; median; user range; K stage range; slices range" "$(printf '%s ' "${ws[@]}"); $(median "${ws[@]}") s; $(range "${us[@]}") s; $(range "${ks[@]}") s; $(range "${ss[@]}") s" "$c"
  done <<'LIST_'
1 R
0.25 R
0.25 1 --lod full
LIST_
  # the disk's reads of the level-2 frame: page cache dropped, the binary cached beforehand
  c="fv-render ph512.fvs -o z025.png --view-dir 1,0.7,0.5 --step 1 --zoom 0.25 --mem 1G"
  [ "$LIST" = 0 ] && { drop; fv-render --help > /dev/null; }
  run lod_fsin fv-render ph512.fvs -o z025.png --view-dir 1,0.7,0.5 --step 1 --zoom 0.25 --mem 1G && [ "$LIST" = 0 ] && \
    fig "$S" "zoom 0.25: GNU time file-system inputs (cache dropped, binary cached)" "$(fsin lod_fsin)" "/usr/bin/time -v $c"
  [ "$LIST" = 0 ] && fig "$S" read_ahead_kb "$(cat /sys/block/*/queue/read_ahead_kb 2>/dev/null | head -1)" "cat /sys/block/vda/queue/read_ahead_kb"
  endblock ;;

realdata)
  # FORMATS.md '# Measured' (the commands name target/release: BIN here)
  block realdata; S="FORMATS measured"
  MRI=$DATA/mri-colin27/ch2better.nii.gz; CT=$DATA/ct-head/dicom
  [ -e "$MRI" ] && [ -e "$CT" ] || [ "$LIST" = 1 ] || { rec fail "$S" data "missing under $DATA" ""; endblock; continue; }
  plan mri_plan fv-prep "$MRI" -o mri.fvs --mem 128M --print-plan
  [ "$LIST" = 0 ] && fig "$S" "MRI plan" "$(grep -E 'pass 1|memory' "$OUT/raw/mri_plan.plan" | tr -s ' ' | paste -sd';')" "fv-prep ../shared/data/mri-colin27/ch2better.nii.gz -o /tmp/mri.fvs --mem 128M --print-plan"
  while read -r name; do
    ws=(); rs=()
    for r in $(seq $RUNS); do
      case $name in
        mri) c="/usr/bin/time -v target/release/fv-prep ../shared/data/mri-colin27/ch2better.nii.gz -o /tmp/mri.fvs --mem 128M -q"
             run rd_${name}_$r fv-prep "$MRI" -o mri.fvs --mem 128M -q ;;
        ct) c="/usr/bin/time -v target/release/fv-prep ../shared/data/ct-head/dicom -o /tmp/ct.fvs --mem 128M -q"
             run rd_${name}_$r fv-prep "$CT" -o ct.fvs --mem 128M -q ;;
        render) c="/usr/bin/time -v target/release/fv-render /tmp/ct.fvs -o /tmp/r.png --tf ct-bone --view posterior --mem 128M -q"
             run rd_${name}_$r fv-render ct.fvs -o r.png --tf ct-bone --view posterior --mem 128M -q ;;
      esac
      [ "$LIST" = 1 ] && break
      ws+=($(wall rd_${name}_$r)); rs+=($(rss rd_${name}_$r))
    done
    [ "$LIST" = 0 ] && fig "$S" "$name peak RSS (max of $RUNS), wall (range)" "$(kb2 "$(printf '%s\n' "${rs[@]}" | sort -g | tail -1)"), $(range "${ws[@]}") s" "$c"
  done <<'LIST_'
mri
ct
render
LIST_
  [ "$LIST" = 0 ] && fig "$S" "output sizes MRI, CT" "$(size mri.fvs); $(size ct.fvs)" "stat -c %s"
  endblock ;;

mpi)
  # BENCHMARKS '## Scaling out: MPI ranks' (a build with --features mpi: MPI_BIN)
  block mpi; S="scaling out"
  if [ -z "${MPI_BIN:-}" ] || [ ! -x "${MPI_BIN:-}/fv-prep" ]; then rec meta skipped "mpi: set MPI_BIN to target/release of cargo build --release --features mpi --bins"; endblock; continue; fi
  M=$(realpath "$MPI_BIN"); N=$N256; MR="mpirun --allow-run-as-root --oversubscribe"
  [ "$LIST" = 0 ] && fig "$S" "Open MPI" "$(mpirun --version 2>&1 | head -1)" "mpirun --version"
  run mpi_synth "$M/fv-synth" phantom --dims $N,$N,$N --dtype u16 -o p256.nrrd -q
  plan mpi_plan "$M/fv-prep" p256.nrrd -o a.fvs --print-plan
  plan mpi_plan2 $MR -n 2 "$M/fv-prep" p256.nrrd -o b.fvs --threads 1 --print-plan
  [ "$LIST" = 0 ] && { fig "$S" "p256 stored" "$(grep stored "$OUT/raw/mpi_plan.plan" | tr -s ' ')" "fv-prep p256.nrrd -o a.fvs --print-plan"
    fig "$S" "mpirun -n 2 fv-prep --print-plan" "$(grep -iE 'exchange|rank|memory' "$OUT/raw/mpi_plan2.plan" | tr -s ' ' | paste -sd';')" "mpirun -n 2 fv-prep p256.nrrd -o b.fvs --threads 1 --print-plan"; }
  # rank-wise GNU time: each rank writes raw/NAME.rankR.time
  mrun() {  # NAME NP CMD...: mpirun -n NP, each rank under /usr/bin/time
    local n=$1 np=$2; shift 2
    [ "$LIST" = 1 ] && { echo "  mpirun --oversubscribe -n $np $*"; return 0; }
    local t0=$(date +%s.%N)
    $MR -n $np bash -c 'exec /usr/bin/time -f "%e %U %M" -o "$0.rank${OMPI_COMM_WORLD_RANK:-0}.time" "$@"' "$OUT/raw/$n" "$@" > "$OUT/raw/$n.out" 2> "$OUT/raw/$n.err" < /dev/null
    local rc=$?; awk -v a=$t0 -v b=$(date +%s.%N) 'BEGIN{printf "%.2f\n", b-a}' > "$OUT/raw/$n.wall"; [ $rc = 0 ] || rec fail "$S" "$n" "rc=$rc" "mpirun -n $np $*"; return $rc
  }
  mwall() { cat "$OUT/raw/$1.wall" 2>/dev/null; }       # the whole mpirun, as the docs' wall
  mrss() { cat "$OUT/raw/$1".rank*.time 2>/dev/null | awk '{printf "%s%s kB", sep, $3; sep=", "}'; }
  musr() { cat "$OUT/raw/$1".rank*.time 2>/dev/null | awk '{printf "%s%s s", sep, $2; sep=" + "}'; }
  # the prep table, median of RUNS, alternating
  declare -A mw=()
  for r in $(seq $RUNS); do
    run mp_a_$r "$M/fv-prep" p256.nrrd -o a.fvs --threads 2 -q && [ "$LIST" = 0 ] && mw[a]="${mw[a]:-} $(wall mp_a_$r)"
    mrun mp_c_$r 1 "$M/fv-prep" p256.nrrd -o c.fvs --threads 1 -q && [ "$LIST" = 0 ] && mw[c]="${mw[c]:-} $(mwall mp_c_$r)"
    mrun mp_b_$r 2 "$M/fv-prep" p256.nrrd -o b.fvs --threads 1 && [ "$LIST" = 0 ] && mw[b]="${mw[b]:-} $(mwall mp_b_$r)"
    [ "$LIST" = 1 ] && break
  done
  [ "$LIST" = 0 ] && {
    fig "$S" "fv-prep 1 rank × 2 threads: wall median, peak RSS" "$(median ${mw[a]}) s, $(kb2 "$(rss mp_a_1)")" "fv-prep p256.nrrd -o a.fvs --threads 2 -q"
    fig "$S" "mpirun -n 1 fv-prep: wall median, peak RSS" "$(median ${mw[c]}) s, $(mrss mp_c_1)" "mpirun -n 1 fv-prep p256.nrrd -o c.fvs --threads 1 -q"
    fig "$S" "mpirun -n 2 fv-prep: wall median, peak RSS per rank" "$(median ${mw[b]}) s, $(mrss mp_b_1)" "mpirun -n 2 fv-prep p256.nrrd -o b.fvs --threads 1"
    fig "$S" "mpirun -n 2 fv-prep: bytes sent (rank 0's line)" "$(grep -h 'sent' "$OUT/raw/mp_b_1.err" | head -2 | paste -sd';')" "mpirun -n 2 fv-prep p256.nrrd -o b.fvs --threads 1"
    fig "$S" "a.fvs = b.fvs = c.fvs" "$(cmp a.fvs b.fvs && cmp a.fvs c.fvs && echo identical || echo DIFFERENT)" "cmp"; }
  # turntable of 4 frames
  mw=()
  for r in $(seq $RUNS); do
    run mt_1_$r "$M/fv-render" a.fvs -o t1.png --turntable 4 --threads 2 -q && [ "$LIST" = 0 ] && mw[t1]="${mw[t1]:-} $(wall mt_1_$r)"
    mrun mt_2_$r 2 "$M/fv-render" a.fvs -o t2.png --turntable 4 --threads 1 -q && [ "$LIST" = 0 ] && mw[t2]="${mw[t2]:-} $(mwall mt_2_$r)"
    [ "$LIST" = 1 ] && break
  done
  [ "$LIST" = 0 ] && {
    fig "$S" "turntable 4, 1 × 2: wall median, peak RSS" "$(median ${mw[t1]}) s, $(kb2 "$(rss mt_1_1)")" "fv-render a.fvs -o t.png --turntable 4 --threads 2 -q"
    fig "$S" "turntable 4, 2 × 1: wall median" "$(median ${mw[t2]}) s" "mpirun -n 2 fv-render a.fvs -o t.png --turntable 4 --threads 1 -q"
    s=identical; for f in 0 1 2 3; do cmp -s t1_000$f.png t2_000$f.png || s=DIFFERENT; done; fig "$S" "turntable frames 1 × 2 = 2 × 1" "$s" "cmp t1_000N.png t2_000N.png"; }
  # one frame on P ranks (p256.fvs = a.fvs), three runs each in the order listed, alternating
  ln -sf a.fvs p256.fvs
  plan mf_plan "$M/fv-render" p256.fvs -o d.png --print-plan --shading on
  [ "$LIST" = 0 ] && fig "$S" "one frame plan" "$(grep -E '^K:|image|store' "$OUT/raw/mf_plan.plan" | tr -s ' ' | paste -sd';')" "fv-render p256.fvs -o d.png --print-plan --shading on"
  for r in $(seq $RUNS); do
    i=0
    while read -r np th mode; do
      i=$((i+1)); x=$([ "$mode" = iso ] && echo "--iso 500" || echo ""); o=$([ "$mode" = iso ] && echo i || echo d)
      [ "$LIST" = 0 ] && rec meta loadavg "one frame $i run $r: $(cat /proc/loadavg)"
      if [ $np = 2 ]; then mrun mf_${i}_$r 2 "$M/fv-render" p256.fvs -o ${o}_2x1.png $x --shading on --threads 1
      else run mf_${i}_$r "$M/fv-render" p256.fvs -o ${o}_1x$th.png $x --shading on --threads $th -q
        [ "$LIST" = 0 ] && { wall mf_${i}_$r > "$OUT/raw/mf_${i}_$r.wall"; echo "$(tv "$OUT/raw/mf_${i}_$r.time" 'Elapsed (wall clock) time (h:mm:ss or m:ss)') $(usr mf_${i}_$r) $(rss mf_${i}_$r)" > "$OUT/raw/mf_${i}_$r.rank0.time"; }; fi
      [ "$LIST" = 0 ] && fig "$S" "one frame $mode $np rank × $th thread run $r: wall, user per rank, peak RSS per rank" "$(mwall mf_${i}_$r) s, $(musr mf_${i}_$r), $(mrss mf_${i}_$r)" "$([ $np = 2 ] && echo "mpirun -n 2 fv-render p256.fvs -o $o.png $x --shading on --threads 1" || echo "fv-render p256.fvs -o $o.png $x --shading on --threads $th -q")"
      [ "$LIST" = 0 ] && [ $np = 2 ] && [ $r = 1 ] && fig "$S" "one frame $mode 2 ranks: report" "$(grep -h 'sent\|K stage' "$OUT/raw/mf_${i}_$r.err" | tr -s ' ' | paste -sd';')" "mpirun -n 2 fv-render p256.fvs -o $o.png $x --shading on --threads 1 (stderr)"
    done <<'LIST_'
1 2 dvr
1 1 dvr
2 1 dvr
1 2 iso
1 1 iso
2 1 iso
LIST_
    [ "$LIST" = 1 ] && break
  done
  [ "$LIST" = 0 ] && for o in d i; do fig "$S" "one frame $o: 1 × 2 = 1 × 1 = 2 × 1" "$(cmp ${o}_1x2.png ${o}_1x1.png && cmp ${o}_1x2.png ${o}_2x1.png && echo identical || echo DIFFERENT)" "cmp"; done
  rm -f p256.nrrd t1_*.png t2_*.png; endblock ;;

benches)
  # criterion benches the docs quote (composite, window2d, points, slice2d, fft_rates); cargo in REPO
  block benches; S="benches"
  [ "$SMALL" = 1 ] && { rec meta skipped "benches (SMALL=1)"; endblock; continue; }
  for b in window2d composite points slice2d fft_rates; do
    c="cargo bench --bench $b"
    [ "$LIST" = 1 ] && { echo "  (cd $REPO && $c)"; continue; }
    (cd "$REPO" && cargo bench --bench $b) > "$OUT/raw/bench_$b.out" 2> "$OUT/raw/bench_$b.err" < /dev/null || rec fail "$S" "$b" "rc=$?" "$c"
    # criterion: "name   time:   [low mid high]" (the name may be on the line before)
    awk '/time:/{ h=$0; sub(/[ \t]*time:.*/, "", h); if (h != "") name=h; t=$0; sub(/.*\[/, "", t); sub(/\].*/, "", t); split(t, a, " "); print name "\t" a[3] " " a[4]; next } { name=$0 }' "$OUT/raw/bench_$b.out" |
      while IFS=$'\t' read -r n v; do fig "$S" "$n" "$v (criterion median estimate)" "$c"; done
  done
  endblock ;;

tests)
  # the deterministic figures tests print but assert only against bounds (docs quote the measured value)
  block tests; S="test-printed"
  [ "$SMALL" = 1 ] && { rec meta skipped "tests (SMALL=1)"; endblock; continue; }
  i=0
  while read -r what; do
    i=$((i+1)); c="cargo test --release $what -- --nocapture"
    [ "$LIST" = 1 ] && { echo "  (cd $REPO && $c)"; continue; }
    (cd "$REPO" && eval "cargo test --release $what -- --nocapture") > "$OUT/raw/test_$i.out" 2>&1 < /dev/null || rec fail "$S" "$what" "rc=$?" "$c"
    # every printed figure line of the test (the docs quote them), one record each
    grep -E '[0-9]' "$OUT/raw/test_$i.out" | grep -iE 'worst|measured|mean|max|error|ratio|offset|pixels|fv |interpolant|catmull' |
      grep -vE '^(test |running |     Running|   Compiling|    Finished)' | head -60 |
      while IFS= read -r line; do fig "$S" "$what" "$(echo "$line" | tr '\t' ' ' | tr -s ' ')" "$c"; done
    fig "$S" "$what: result" "$(grep -E '^test result' "$OUT/raw/test_$i.out" | tail -1)" "$c"
  done <<'LIST_'
--test render_fourier zoomed
--test render_fourier bandlimited_matches
--lib window2d
--test render_lod
--test render_exact marschner_lobb_ext_iso_normals
LIST_
  if [ -n "${MPI_BIN:-}" ]; then
    c="cargo test --release --features mpi --test mpi_launch mpirun_ranks_of_one_frame -- --nocapture"
    [ "$LIST" = 1 ] && echo "  (cd $REPO && $c)" || { (cd "$REPO" && $c) > "$OUT/raw/test_mpi.out" 2>&1 < /dev/null || rec fail "$S" mpi_launch "rc=$?" "$c"
      fig "$S" "mpi_launch peak RSS per rank" "$(grep -oE '[0-9]{7,} bytes|peak[^,;]*' "$OUT/raw/test_mpi.out" | paste -sd';')" "$c"; }
  fi
  endblock ;;

fvbench)
  block fvbench; S="fv-bench"
  [ -x "$BIN/fv-bench" ] || { rec fail "$S" binary "missing" ""; endblock; continue; }
  if [ "$SMALL" = 1 ]; then a=(--suite quick --tiny); else a=(--suite full); fi
  c="./target/release/fv-bench ${a[*]} -o $OUT/bench-full"
  [ "$LIST" = 1 ] && { echo "  (cd $REPO && $c)"; echo "  (cd $REPO && ./target/release/fv-bench -o $OUT/bench-full --summarize --update-doc docs/BENCHMARKS.md)  # UPDATE_DOC=1"; continue; }
  (cd "$REPO" && /usr/bin/time -v -o "$OUT/raw/fvbench.time" "$BIN/fv-bench" "${a[@]}" -o "$OUT/bench-full") > "$OUT/raw/fvbench.out" 2> "$OUT/raw/fvbench.err" || rec fail "$S" run "rc=$?" "$c"
  fig "$S" "run" "$(wall fvbench) s; results $OUT/bench-full/results.json; commit $(python3 -c "import json,sys; print(json.load(open(sys.argv[1]))['machine'].get('git_commit'))" "$OUT/bench-full/results.json" 2>/dev/null)" "$c"
  if [ "${UPDATE_DOC:-0}" = 1 ]; then
    (cd "$REPO" && "$BIN/fv-bench" -o "$OUT/bench-full" --summarize --update-doc docs/BENCHMARKS.md) >> "$OUT/raw/fvbench.err" 2>&1 || rec fail "$S" update-doc "rc=$?" ""
    fig "$S" "update-doc" "$(tail -1 "$OUT/raw/fvbench.err")" "fv-bench -o $OUT/bench-full --summarize --update-doc docs/BENCHMARKS.md"
  fi
  endblock ;;

images)
  # FORMATS.md's pictures (made at cc230d9; the commands were not recorded: 257×170 is zoom 1 of the CT)
  block images; S="images"; mkdir -p "$OUT/img"
  CTN=$DATA/ct-head/ct-head.nrrd; MRI=$DATA/mri-colin27/ch2better.nii.gz
  run img_prep fv-prep "$CTN" -o cti.fvs -q && run img_prepm fv-prep "$MRI" -o mrii.fvs -q
  while read -r name args; do
    run img_$name fv-render cti.fvs -o "$OUT/img/$name.png" $args -q
    [ "$LIST" = 0 ] && fig "$S" "$name.png" "$(file -b "$OUT/img/$name.png" | cut -d, -f2 | tr -d ' ')" "fv-render ct.fvs -o $name.png $args"
  done <<'LIST_'
ct-bone --tf ct-bone --view posterior
ct-skin --tf ct-skin --view posterior
ct-skin-iso --tf ct-skin --iso -400 --view posterior
LIST_
  run img_mri fv-render mrii.fvs -o "$OUT/img/mri.png" --tf mri --view-dir 0,-1,0 --zoom 0.5 -q
  run img_sheet fv-render cti.fvs --turntable 6 --contact-sheet "$OUT/img/ct-turntable-sheet.png" --tf ct-bone --zoom 0.25 -q
  [ "$LIST" = 0 ] && for f in mri ct-turntable-sheet; do fig "$S" "$f.png" "$(file -b "$OUT/img/$f.png" | cut -d, -f2 | tr -d ' ')" "see raw/img_*.err"; done
  endblock ;;

identity)
  # ARCHITECTURE 'Renders through the restructuring' (#15): OLD = target/release of 41341f5
  block identity; S="byte identity"
  [ -n "${OLD:-}" ] || { rec meta skipped "identity: set OLD"; endblock; continue; }
  c="tools/byte_identity.sh $OLD $BIN"
  [ "$LIST" = 1 ] && { echo "  $c"; continue; }
  "$REPO/tools/byte_identity.sh" "$OLD" "$BIN" > "$OUT/raw/identity.out" 2>&1; rc=$?
  fig "$S" "identical scenes" "$(grep -c ' identical$' "$OUT/raw/identity.out") of $(grep -c '^[0-9]' "$OUT/raw/identity.out") (rc=$rc)" "$c"
  endblock ;;

*) echo "remeasure: unknown block '$blk'" >&2; exit 2 ;;
esac
done
# the large files (1024³ .fvs ≈ 5 GB) go unless KEEP=1
[ "$LIST" = 1 ] || { rec meta end "$(date -u +%FT%TZ)"; rm -rf "$W"/*.nrrd "$W"/scratch; [ "${KEEP:-0}" = 1 ] || rm -f "$W"/*.fvs; }
