#!/usr/bin/env bash
# The README picture of the live view (`make screenshot-live`), taken headless as `make
# screenshot` takes the recording's: a robot runs (`ohsn up local --clock realtime`), `ohsn view`
# watches it exactly as an operator's would, and streams into a rerun relay; after a while a
# viewer on Xvfb (Mesa's Vulkan) joins the relay, receives what `ohsn view` sent so far, and
# saves what it shows. Needs Debian's xvfb and mesa-vulkan-drivers.
set -euo pipefail
VENV=${VENV:-.venv}
PNG=${1:-docs/live_view.png}
SECONDS_LIVE=${SECONDS_LIVE:-25}
work=$(mktemp -d)
port_of() { "$VENV/bin/python" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
zport=$(port_of)
rport=$(port_of)
pids=()
relay=
cleanup() {
  # SIGTERM: a background job of a script ignores SIGINT
  for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
  kill -TERM -- "-$relay" 2>/dev/null || true
  for p in "${pids[@]}" "$relay"; do wait "$p" 2>/dev/null || true; done
  rm -rf "$work"
}
trap cleanup EXIT
export RUST_LOG=error  # keeps rerun's warnings (software rasterizer, Docker) out of the picture
(cd "$work" && exec "$OLDPWD/$VENV/bin/ohsn" up local --clock realtime --forever \
  --robot-id live --port "$zport" >up.log 2>&1) &
pids+=($!)
# A group of its own: `rerun` is a Python wrapper that does not pass signals to the binary.
setsid "$VENV/bin/rerun" --serve-relay --port "$rport" >"$work/relay.log" 2>&1 &
relay=$!
sleep 5
"$VENV/bin/ohsn" view --robot-id live --connect "tcp/127.0.0.1:$zport" \
  --viewer "rerun+http://127.0.0.1:$rport/proxy" >"$work/view.log" 2>&1 &
pids+=($!)
sleep "$SECONDS_LIVE"
xvfb-run -a -s "-screen 0 3840x2160x24" "$VENV/bin/rerun" "rerun+http://127.0.0.1:$rport/proxy" \
  --window-size 1600x900 --screenshot-to "$PNG"
"$VENV/bin/python" -c 'import sys; from PIL import Image; im = Image.open(sys.argv[1]).convert("RGB"); im.resize((im.width // 2, im.height // 2), Image.LANCZOS).save(sys.argv[1], optimize=True)' "$PNG"
echo "wrote $PNG (the live view of a running ohsn up local, after ${SECONDS_LIVE} s)"
