#!/bin/bash
# record.sh BIN_DIR OUT: a real small recording (rigd armed, plant-sim, rigctl record).
set -e
B=$1; OUT=$2; R=fuzzrec$$
"$B/rigd" --rig $R --arm > ${TMPDIR:-/tmp}/fuzzseed-rigd.log 2>&1 &
RIGD=$!
trap 'kill -INT $RIGD 2>/dev/null; wait $RIGD' EXIT
sleep 1.5
"$B/rigctl" record --rig $R --out "$OUT" --duration 1.0 > ${TMPDIR:-/tmp}/fuzzseed-rec.log 2>&1 &
REC=$!
sleep 0.5
"$B/plant-sim" run --rig $R --duration 0.003 --onset 0.001 > ${TMPDIR:-/tmp}/fuzzseed-ps.log 2>&1
wait $REC
cat ${TMPDIR:-/tmp}/fuzzseed-rec.log
