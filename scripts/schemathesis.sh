#!/usr/bin/env bash
# Property-based check of the live API against its own OpenAPI document (schemathesis):
# starts `aquadepth serve` on a free loopback port with API keys required, lets schemathesis
# generate requests for every operation from /openapi.json (bounded: a fixed number of
# examples per operation and a fixed seed, so a run is reproducible), and fails on any
# finding — a 5xx, a response that breaks the document (status, content type, headers, body
# schema), or a schema-invalid request the server accepts. Not checked: that every
# schema-valid request is accepted (schemathesis's positive_data_acceptance), because what
# makes an upload valid is its content — a decodable image, a ground truth with a stated unit,
# a points CSV with its header — which no JSON Schema states; docs/http.md says more.
#
# Usage: scripts/schemathesis.sh [BINARY]   (default: target/debug/aquadepth, built by the suite)
#        scripts/schemathesis.sh --install  (only create the tool's venv; scripts/test.sh does
#                                            this while the Rust build runs)
# Environment: ST_MAX_EXAMPLES (default 40), ST_SEED (default 1).
# The tool lives in <repo>/.venv-schemathesis (git-ignored), created on first use from the
# pinned versions in scripts/schemathesis-requirements.txt (the only step that needs the
# package index). The last line is a one-line summary.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

BIN="${1:-target/debug/aquadepth}"
PYTHON="${PYTHON:-python3}"
VENV=.venv-schemathesis
REQS=scripts/schemathesis-requirements.txt
stamp="$VENV/.pins"
if [[ ! -x "$VENV/bin/st" || ! -f "$stamp" ]] || ! cmp -s "$stamp" "$REQS"; then
    echo "schemathesis: installing the pinned tool into $VENV" >&2
    rm -rf "$VENV"
    "$PYTHON" -m venv "$VENV"
    "$VENV/bin/pip" install --quiet --disable-pip-version-check -r "$REQS"
    cp "$REQS" "$stamp"
fi
[[ "${1:-}" == "--install" ]] && exit 0

work="$(mktemp -d)"
server_pid=""
cleanup() {
    [[ -n "$server_pid" ]] && kill "$server_pid" 2>/dev/null && wait "$server_pid" 2>/dev/null
    rm -rf "$work"
}
trap cleanup EXIT

key="st-$(od -An -N8 -tx8 /dev/urandom | tr -d ' ')"
echo "$key" >"$work/keys"
port="$("$PYTHON" -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')"
# One live source (`rov`, the documented example name) so GET /sources/{name} has a 200 to
# reach; nothing sends to its port, so its ffmpeg just waits (or, without ffmpeg, it reports that).
"$BIN" serve --addr "127.0.0.1:$port" --api-keys-file "$work/keys" --log-format json \
    --source "rov=udp://127.0.0.1:$port" \
    >"$work/server.log" 2>&1 &
server_pid=$!
for _ in $(seq 1 300); do
    if "$PYTHON" -c 'import sys, urllib.request; urllib.request.urlopen(sys.argv[1], timeout=1)' \
        "http://127.0.0.1:$port/readyz" >/dev/null 2>&1; then break; fi
    if ! kill -0 "$server_pid" 2>/dev/null; then
        echo "schemathesis: the server exited at start:" >&2
        cat "$work/server.log" >&2
        exit 1
    fi
    sleep 0.1
done

# Cross-parameter rules that JSON Schema cannot state: scripts/schemathesis_hooks.py.
# /stream and /sources/{name}/watch are WebSockets (an HTTP client cannot speak them);
# tests/server/http_stream.rs and http_sources.rs cover them.
set +e
SCHEMATHESIS_HOOKS=schemathesis_hooks PYTHONPATH="scripts${PYTHONPATH:+:$PYTHONPATH}" \
"$VENV/bin/st" run "http://127.0.0.1:$port/openapi.json" \
    --exclude-path /stream \
    --exclude-path '/sources/{name}/watch' \
    --header "Authorization: Bearer $key" \
    --checks all \
    --exclude-checks positive_data_acceptance \
    --max-examples "${ST_MAX_EXAMPLES:-40}" \
    --seed "${ST_SEED:-1}" \
    --workers 1 \
    --generation-database none \
    --request-timeout 60 \
    --no-color \
    --report-dir "$work/report"
rc=$?
set -e
if ! kill -0 "$server_pid" 2>/dev/null; then
    echo "schemathesis: the server died during the run; its log:" >&2
    tail -50 "$work/server.log" >&2
    rc=1
fi
if ((rc == 0)); then
    echo "schemathesis: no findings against the live OpenAPI document"
else
    echo "schemathesis: findings (exit $rc): the server and its OpenAPI document disagree"
fi
exit "$rc"
