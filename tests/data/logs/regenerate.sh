#!/bin/sh
# Regenerate the golden logs in this folder (see README.md for what each one is).
# Runs LIGGGHTS for real; takes about half a minute on 2 cores.  Run from anywhere:
#   sh tests/data/logs/regenerate.sh
# Timings, dates and the cut point of the killed log differ from run to run;
# tests check only what the engine computes deterministically, plus structure.
set -eu
HERE=$(cd "$(dirname "$0")" && pwd)
TUT=/usr/share/doc/liggghts/examples/LIGGGHTS/Tutorials_public
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1

# 1. packing tutorial, serial, unmodified.
cp -r "$TUT/packing" "$WORK/packing"
(cd "$WORK/packing" && liggghts -in in.packing -log log.liggghts > screen.txt)
cp "$WORK/packing/log.liggghts" "$HERE/packing.log"

# 2. chute_wear tutorial, 2 MPI ranks, unmodified.
cp -r "$TUT/chute_wear" "$WORK/chute_wear"
(cd "$WORK/chute_wear" && mpirun -np 2 liggghts -in in.chute_wear -log log.liggghts > screen.txt)
cp "$WORK/chute_wear/log.liggghts" "$HERE/chute_wear_np2.log"

# 3. chute_wear tutorial, serial, killed with SIGKILL after 5 s (log ends mid-line).
cp -r "$TUT/chute_wear" "$WORK/killed"
(cd "$WORK/killed" && timeout -s KILL 5 liggghts -in in.chute_wear -log log.liggghts > screen.txt) || true
cp "$WORK/killed/log.liggghts" "$HERE/chute_wear_killed.log"

# 4. our outlet deck, serial: stages, LGH_VAR, thermo_style change, fix massflow/mesh file.
mkdir "$WORK/outlet"
cp "$HERE/decks/in.outlet" "$HERE/decks/outlet.stl" "$WORK/outlet/"
(cd "$WORK/outlet" && liggghts -in in.outlet -log log.liggghts > screen.txt)
cp "$WORK/outlet/log.liggghts" "$HERE/outlet.log"
cp "$WORK/outlet/massflow.txt" "$HERE/outlet_massflow.txt"

# 5. the same deck on 2 MPI ranks: one massflow file per rank (NAME.0, NAME.1).
mkdir "$WORK/outlet_np2"
cp "$HERE/decks/in.outlet" "$HERE/decks/outlet.stl" "$WORK/outlet_np2/"
(cd "$WORK/outlet_np2" && mpirun -np 2 liggghts -in in.outlet -log log.liggghts > screen.txt)
cp "$WORK/outlet_np2/log.liggghts" "$HERE/outlet_np2.log"
cp "$WORK/outlet_np2/massflow.txt.0" "$HERE/outlet_np2_massflow.txt.0"
cp "$WORK/outlet_np2/massflow.txt.1" "$HERE/outlet_np2_massflow.txt.1"

# 6. a failed run: the outlet deck without the obligatory vec_side -> ERROR after the fill run.
mkdir "$WORK/failed"
sed 's/ vec_side 0\. 0\. -1\.//' "$HERE/decks/in.outlet" > "$WORK/failed/in.outlet"
cp "$HERE/decks/outlet.stl" "$WORK/failed/"
(cd "$WORK/failed" && liggghts -in in.outlet -log log.liggghts > screen.txt) || true
cp "$WORK/failed/log.liggghts" "$HERE/outlet_failed.log"

liggghts -help 2>/dev/null | head -n 3 || true
ls -l "$HERE"
