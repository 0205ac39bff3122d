#!/usr/bin/env bash
# The workflow of docs/guide/workflow.md on the emulated rig, end to end:
# serve the rig, calibrate the jaw and the static pose hands-free, record
# sessions, align them, train with a held-out session, evaluate, teleoperate.
#
#   bash examples/workflow.sh [FOLDER]       # about 3 minutes; FOLDER: out/workflow
#
# On real devices, replace the rig's two URLs by your board's and tracker's
# (add --tools wrist=wrist.rom,tool=tool.rom to record). SESSIONS, SECONDS
# and EPOCHS set the sizes; the test suite runs it small.
set -euo pipefail
folder=${1:-out/workflow}
sessions=${SESSIONS:-3}
seconds=${SECONDS_PER_SESSION:-40}
epochs=${EPOCHS:-60}
mkdir -p "$folder"
cd "$folder"

# One simulated surgeon on the glove board and the Polaris at once; its first
# two lines are the two device URLs.
exec 3< <(exec handtool emulate rig)
rig=$!
trap 'kill "$rig" 2>/dev/null || true' EXIT
read -r board <&3
read -r tracker <&3

# Hands-free: the operator holds each jaw angle, then the hand flat, still.
handtool calibrate jaw --board "$board" --hands-free -o jaw.json
handtool calibrate pose --board "$board" --hands-free -o pose.json

recordings=()
for k in $(seq 1 "$sessions"); do
    handtool record --board "$board" --tracker "$tracker" \
        --calibration jaw.json --calibration pose.json \
        --duration "$seconds" --notes "emulated rig, session $k" -o "s0$k.mcap"
    recordings+=("s0$k.mcap")
done

# The lag of each session is reported, and whether it is confident.
handtool align "${recordings[@]}" --skip 1 -o data.npz
handtool align "${recordings[-1]}" --skip 1 -o held_out.npz

# The last session is held out: Table 1 on it, then the same from the file.
handtool train --data data.npz --model dfnn --layers 2 --units 20 \
    --epochs "$epochs" --test-sessions 1 -o dfnn.handtool
handtool evaluate dfnn.handtool --data held_out.npz

# The glove drives the instrument: commands as JSON lines on stdout.
handtool teleop dfnn.handtool --board "$board" --pose pose.json --sink stdout --duration 3
