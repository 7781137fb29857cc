#!/bin/bash
# Runs every fuzz target (or those named) one after the other for a number of executions
# and prints a table: target, executions, edges covered (libFuzzer's final cov:), corpus
# (units and bytes), crashes (new artifacts), wall time.
#
#   fuzz/run.sh [-n RUNS] [-w WIRE_RUNS] [-t SECONDS] [TARGET...]
#
# RUNS (default 1000000) is -runs for each target, WIRE_RUNS (default 10000000) for
# wire_binary and wire_ascii. Each target starts from the committed seeds in
# fuzz/corpus/<target>/ and keeps what it finds in fuzz/target/corpus/<target>/ (not
# committed). Crashes land in fuzz/artifacts/<target>/; the log of a run is
# fuzz/target/logs/<target>.log. -t SECONDS also stops each target after that long
# (libFuzzer's -max_total_time; 0: no limit). Needs the nightly toolchain and cargo-fuzz.
set -euo pipefail
cd "$(dirname "$0")"

RUNS=1000000
WIRE_RUNS=10000000
MAX_TIME=0
while getopts "n:w:t:" opt; do
    case $opt in
        n) RUNS=$OPTARG ;;
        w) WIRE_RUNS=$OPTARG ;;
        t) MAX_TIME=$OPTARG ;;
        *) sed -n '2,15p' "$0"; exit 2 ;;
    esac
done
shift $((OPTIND - 1))
TARGETS=("$@")
if [ ${#TARGETS[@]} -eq 0 ]; then
    mapfile -t TARGETS < <(cargo +nightly fuzz list)
fi

# Per target: the longest input (bytes); an execution's time grows with it. 256 bytes of
# wire stream hold ~10 binary frames or lines, twice the decoders' buffers (60 and 128
# bytes): longer streams only repeat what shorter ones do, ~4x slower (measured: ~10k/s at
# 512, ~1.3k/s at 4096 for ASCII). 1024 bytes of sample stream are ~100 samples, more
# than the invalid-sample run (20) that latches a fault, and 4096 bytes ~500, enough for the
# sensor checks (a 10-sample auto-zero, then blocks of 64; a clip's bound is 100); the MCAP
# seeds are a real recording of 12 kB (30 samples of every stream); a controller snapshot
# is ~6.3 kB, and its patched forms and the samples after adoption need a few hundred more.
max_len() {
    case $1 in
        wire_binary | wire_ascii) echo 256 ;;
        config | pulse_csv) echo 8192 ;;
        control_request) echo 1024 ;;
        pipeline_samples) echo 4096 ;;
        snapshot) echo 16384 ;;
        mcap_reader) echo 16384 ;;
        *) echo 4096 ;;
    esac
}

cargo +nightly fuzz build >/dev/null
mkdir -p target/logs
rows=()
for t in "${TARGETS[@]}"; do
    n=$RUNS
    case $t in wire_binary | wire_ascii) n=$WIRE_RUNS ;; esac
    work=target/corpus/$t
    mkdir -p "$work" "corpus/$t" "artifacts/$t"
    before=$(find "artifacts/$t" -type f | wc -l)
    start=$(date +%s)
    # -malloc_limit_mb: a single allocation beyond it is reported (an allocation sized by
    # a length field the input does not back); -rss_limit_mb: the whole process.
    dict=()
    [ -f "dict/$t.dict" ] && dict=(-dict="dict/$t.dict")
    set +e
    cargo +nightly fuzz run "$t" "$work" "corpus/$t" -- "${dict[@]}" \
        -runs="$n" -max_total_time="$MAX_TIME" -max_len="$(max_len "$t")" -rss_limit_mb=2048 -malloc_limit_mb=512 \
        -timeout=10 -print_final_stats=1 -close_fd_mask=1 >"target/logs/$t.log" 2>&1
    rc=$?
    set -e
    secs=$(($(date +%s) - start))
    after=$(find "artifacts/$t" -type f | wc -l)
    log=target/logs/$t.log
    # A target that fails before its first report (a bad dictionary line) has none of
    # these: `|| true` so that pipefail does not end the script and lose the table.
    execs=$(awk '/stat::number_of_executed_units:/ {print $2}' "$log" | tail -1 || true)
    cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 | awk '{print $2}' || true)
    corp=$(grep -o 'corp: [0-9]*/[0-9]*[a-zA-Z]*' "$log" | tail -1 | awk '{print $2}' || true)
    rows+=("$(printf '%-17s %12s %7s %12s %7s %6ss%s' "$t" "${execs:-?}" "${cov:-?}" \
        "${corp:-?}" "$((after - before))" "$secs" "$([ $rc -ne 0 ] && echo "  (exit $rc, see $log)")")")
done
printf '%-17s %12s %7s %12s %7s %7s\n' target executions edges corpus crashes time
for r in "${rows[@]}"; do echo "$r"; done
