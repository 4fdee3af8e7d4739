#!/usr/bin/env bash
# Commit only the named paths, serialised across the parallel workers of this tree.
# usage: tools/commit.sh "message" path [path ...]
set -euo pipefail
msg=$1; shift
cd "$(git rev-parse --show-toplevel)"
exec 9>/tmp/facedisk-git.lock
flock 9
git add -- "$@"
git commit -q -m "$msg" -- "$@"
git log --oneline -1
