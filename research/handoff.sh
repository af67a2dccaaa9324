#!/usr/bin/env bash
# Keep an unfinished run across a checkout that is not kept between sessions: copies run NAME's
# config.json, metrics.csv and latest checkpoint step from runs/NAME into research/checkpoints/NAME
# (commit that folder); research/queue.sh puts it back into runs/ and resumes the run from it.
#   bash research/handoff.sh NAME      (at a session's end, with the run stopped or between checkpoints)
#   git add research/checkpoints/NAME && git commit -m "..."
# Once NAME finishes and its outputs are committed under research/runs/, git rm research/checkpoints/NAME.
set -euo pipefail
cd "$(dirname "$0")/.."
name=${1:?usage: research/handoff.sh NAME (a folder under runs/)}
src=runs/$name
step=$(ls "$src/checkpoints/state" 2>/dev/null | grep -E '^[0-9]+$' | sort -n | tail -1 || true)
[ -n "$step" ] && [ -f "$src/checkpoints/state/$step/commit_success.txt" ] || { echo "no finished checkpoint step under $src/checkpoints/state" >&2; exit 2; }
dst=research/checkpoints/$name
rm -rf "$dst.tmp" && mkdir -p "$dst.tmp/state"
cp "$src/config.json" "$src/metrics.csv" "$dst.tmp/"
cp -r "$src/checkpoints/state/$step" "$dst.tmp/state/"
rm -rf "$dst" && mv "$dst.tmp" "$dst"
echo "$dst: step $step ($(du -sh "$dst" | cut -f1))"
