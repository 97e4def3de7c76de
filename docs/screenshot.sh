#!/usr/bin/env bash
# Regenerates docs/images/dashboard.png: starts `atid serve` on its embedded default (debug build,
# free ports), lets the loops run for a while, and photographs the dashboard in headless Chromium.
# Needs `./dev setup` (Chromium, chromedriver, selenium in .venv). Usage: docs/screenshot.sh [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
WAIT=${1:-40}
cargo build -q -p atid --bin atid
work=$(mktemp -d)
trap 'kill "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true; rm -rf "$work"' EXIT
export ORT_DYLIB_PATH=${ORT_DYLIB_PATH:-$(ls "$ROOT"/.venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so* | head -1)}
(cd "$work" && ATI_TOKEN=screenshot RUST_LOG=warn ATI_CONFIG=embedded exec "$ROOT/target/debug/atid" serve --grpc 127.0.0.1:0 --http 127.0.0.1:0 > "$work/out" 2>&1) &
pid=$!
for _ in $(seq 100); do grep -q '^atid listening' "$work/out" 2>/dev/null && break; sleep 0.2; done
http=$(sed -n 's/^atid listening .*http=\([^ ]*\).*/\1/p' "$work/out")
[ -n "$http" ] || { cat "$work/out" >&2; exit 1; }
"$ROOT/.venv/bin/python" "$ROOT/tests/python/screenshot.py" --url "http://$http/#token=screenshot" --wait "$WAIT" --out "$ROOT/docs/images/dashboard.png"
