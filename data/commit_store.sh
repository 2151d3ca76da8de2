#!/usr/bin/env bash
# Commit a results store that a background sweep is writing, chunk by chunk.
#
#   bash data/commit_store.sh data/fig4/fiber3d_L15_fig4.db [MINUTES] [PID]
#
# Every MINUTES (default 30) the store is committed (that path alone, whatever else
# is staged) when its content changed. A commit that a write could have torn is
# not made: the staged copy must pass SQLite's integrity check and hold at least
# the rows of the last commit. Stops after the final commit once process PID
# (the sweep) has ended. Only committed rows outlast the machine.
set -uo pipefail
store=$1; minutes=${2:-30}; pid=${3:-}
cd "$(git -C "$(dirname "$store")" rev-parse --show-toplevel)" || exit 1
store=$(realpath --relative-to=. "$OLDPWD/$store" 2>/dev/null || echo "$store")
rows() { python - "$1" <<'PY'
import sqlite3, sys
con = sqlite3.connect(f"file:{sys.argv[1]}?mode=ro", uri=True)
ok = con.execute("pragma integrity_check").fetchone()[0] == "ok"
print(con.execute("select count(*) from systems").fetchone()[0] if ok else -1)
PY
}
commit_once() {
    [ -f "$store" ] || return 0
    git add -f -- "$store"
    if git diff --cached --quiet -- "$store"; then return 0; fi
    tmp=$(mktemp); git show ":$store" > "$tmp"
    new=$(rows "$tmp" 2>/dev/null || echo -1); rm -f "$tmp"
    old=0
    if git cat-file -e "HEAD:$store" 2>/dev/null; then
        tmp=$(mktemp); git show "HEAD:$store" > "$tmp"; old=$(rows "$tmp"); rm -f "$tmp"
    fi
    if [ "$new" -lt 0 ] || [ "$new" -lt "$old" ]; then
        echo "$(date -Is) $store: staged copy not consistent ($new rows); retry later"
        git reset -q -- "$store"; return 0
    fi
    git commit -q -m "data: $store, $new rows (chunk committed while the sweep runs)" \
        -- "$store" && echo "$(date -Is) committed $store: $new rows"
}
while true; do
    commit_once
    if [ -n "$pid" ] && ! kill -0 "$pid" 2>/dev/null; then commit_once; exit 0; fi
    sleep $((minutes * 60))
done
