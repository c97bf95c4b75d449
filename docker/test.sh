#!/usr/bin/env bash
# End-to-end test of the compose deployment (needs docker + compose, root for debootstrap the
# first time). Steps: base image + wheels (cached), secrets (kept), image build, compose up,
# stress samples / controller commands flow and the OCS frequency changes, security (no auth,
# wrong identity, positive control), controller crash -> fail-safe -> restart -> recovery, the
# logs (viewer address, controller status), the engine scene with a Chromium screenshot of the
# web viewer (particles and plots drawn), live swap (profile "swap"), compose stop/down, the
# recorded MCAP opens and holds the run, the README's copy-out command works.
#   docker/test.sh            full run
#   docker/test.sh --short    skip the swap step (CI)
# Runs under its own compose project (shearloop-test) on free host ports; cleans up on exit.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
cd "$here"
short=0
[[ "${1:-}" == "--short" ]] && short=1
T0=$SECONDS
step() { echo "[$((SECONDS - T0))s] == $*"; }
fail() { echo "FAIL: $*" >&2; dump_logs; exit 1; }

if docker compose version >/dev/null 2>&1; then DC=(docker compose); else DC=(docker-compose); fi
export COMPOSE_PROJECT_NAME="${COMPOSE_PROJECT_NAME:-shearloop-test}"
export SESSION="${SESSION:-citest}"
# the flow, security and crash checks count ticks within seconds: they run on the surrogate
# (20 ticks/s); the compose default, the particle engine, is checked after them (step "engine")
export SCENE="${SCENE:-extruder-surrogate}" RTF="${RTF:-0.1}" MODE="${MODE:-realtime}"
freeport() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
export ROUTER_PORT="$(freeport)" VIEWER_PORT="$(freeport)" VIEWER_GRPC_PORT="$(freeport)"
dc() { "${DC[@]}" -f "$here/compose.yaml" "$@"; }
cid() { dc ps -q "$1"; }
probe() { local svc=$1; shift; dc exec -T "$svc" python /opt/shearloop/probe.py "$@"; }
jget() { python3 -c 'import json,sys; d=json.loads(sys.argv[1]); print(eval(sys.argv[2], {}, d))' "$1" "$2"; }
dump_logs() { dc logs --tail=30 2>&1 | tail -120 >&2 || true; }
cleanup() { dc --profile swap down -v --remove-orphans >/dev/null 2>&1 || true; }
trap cleanup EXIT

step "base image and wheels"
./build-base.sh
./gen-secrets.sh
step "image build"
dc build router >/dev/null
step "compose up (project $COMPOSE_PROJECT_NAME, session $SESSION)"
cleanup
dc up -d >/dev/null 2>&1 || { dc up -d; fail "compose up"; }

wait_healthy() {  # service timeout_s
  local end=$((SECONDS + $2)) st
  while (( SECONDS < end )); do
    st="$(docker inspect -f '{{if .State.Health}}{{.State.Health.Status}}{{else}}{{.State.Status}}{{end}}' "$(cid "$1")" 2>/dev/null || true)"
    [[ "$st" == healthy ]] && return 0
    sleep 1
  done
  fail "$1 not healthy after $2 s (last: $st)"
}
for s in router sim controller viewer; do wait_healthy "$s" 90; done
step "all services healthy"

step "flow: stress samples, controller commands, frequency changes"
w="$(probe recorder watch --session "$SESSION" --seconds 5 --config /run/secrets/zenoh_recorder)"
echo "  $w"
[[ "$(jget "$w" 'stress > 20 and commands > 20 and "main" in command_sources')" == True ]] \
  || fail "samples/commands do not flow"
[[ "$(jget "$w" 'omega_max - omega_min > 0.05')" == True ]] || fail "omega does not change"
# healthy means its port accepts inside the container, not that the published port reaches it (a
# viewer bound to 127.0.0.1 is healthy and unreachable: compose passes --bind=0.0.0.0); ask for 30 s
end=$((SECONDS + 30))
while :; do
  code="$(curl -s --max-time 5 -o /dev/null -w '%{http_code}' "http://127.0.0.1:$VIEWER_PORT/" || true)"
  if [[ "$code" == 200 ]] || (( SECONDS >= end )); then break; fi
  sleep 1
done
echo "  web viewer http://127.0.0.1:$VIEWER_PORT/ -> HTTP $code"
[[ "$code" == 200 ]] || fail "web viewer not served"

step "security: unauthenticated client"
r="$(probe viewer intrude --session "$SESSION" --observer-config /run/secrets/zenoh_viewer --no-auth)"
echo "  $r"
[[ "$(jget "$r" 'not opened and observed == 0')" == True ]] || fail "unauthenticated client got in"
step "security: authenticated identity 'viewer' puts ActuatorCommands"
r="$(probe viewer intrude --session "$SESSION" --observer-config /run/secrets/zenoh_viewer --config /run/secrets/zenoh_viewer)"
echo "  $r"
[[ "$(jget "$r" 'opened and sent > 0 and observed == 0 and rejected_events == 0')" == True ]] \
  || fail "viewer identity could put on actuator/**"
step "security: positive control, identity 'controller' (stale commands: seen, rejected by the server)"
r="$(probe controller intrude --session "$SESSION" --observer-config /run/secrets/zenoh_controller --config /run/secrets/zenoh_controller)"
echo "  $r"
[[ "$(jget "$r" 'opened and observed > 0 and rejected_events > 0')" == True ]] \
  || fail "positive control: controller identity's commands did not reach the server"

step "security: liveliness tokens (a fake controller token would make 'main' yield)"
r="$(probe viewer token "shearloop/$SESSION/controller/alive/intruder" --config /run/secrets/zenoh_viewer --observer-config /run/secrets/zenoh_viewer)"
echo "  viewer: $r"
[[ "$(jget "$r" 'not visible')" == True ]] || fail "viewer identity could declare a controller token"
r="$(probe controller token "shearloop/aclprobe/controller/alive/probe" --config /run/secrets/zenoh_controller --observer-config /run/secrets/zenoh_controller)"
echo "  controller (positive control, other session): $r"
[[ "$(jget "$r" 'visible')" == True ]] || fail "positive control: controller token not visible"

step "controller crash (SIGKILL) -> fail-safe -> restart -> recovery"
ctl="$(cid controller)"
restarts0="$(docker inspect -f '{{.RestartCount}}' "$ctl")"
probe recorder watch --session "$SESSION" --seconds 12 --config /run/secrets/zenoh_recorder \
  > "$here/.build/crash-watch.json" 2> "$here/.build/crash-watch.err" &
wpid=$!
# kill only once the watcher listens (under load docker exec takes seconds to get there)
for _ in $(seq 200); do grep -q "watch: subscribed" "$here/.build/crash-watch.err" 2>/dev/null && break; sleep 0.1; done
sleep 0.5
init_pid="$(docker inspect -f '{{.State.Pid}}' "$ctl")"
child="$(ps -o pid= --ppid "$init_pid" | head -1 | tr -d ' ')"
kill -9 "${child:-$init_pid}"
wait "$wpid"
w="$(cat "$here/.build/crash-watch.json")"
echo "  $w"
restarts1="$(docker inspect -f '{{.RestartCount}}' "$ctl")"
echo "  controller restarts: $restarts0 -> $restarts1"
[[ "$(jget "$w" '"failsafe_entered" in events and "failsafe_cleared" in events[events.index("failsafe_entered"):]')" == True ]] \
  || fail "no fail-safe / recovery events"
(( restarts1 > restarts0 )) || fail "controller was not restarted"
wait_healthy controller 60

step "logs: the viewer's full address, the controller's status lines"
want="web viewer: http://localhost:$VIEWER_PORT/?url=rerun+http://127.0.0.1:$VIEWER_GRPC_PORT/proxy"
dc logs --no-color viewer 2>&1 | grep -qF "$want" || fail "viewer log lacks '$want'"
echo "  $want"
line="$(dc logs --no-color controller 2>&1 | grep -E 'tick [0-9]+  eta_r .*set point .*omega .*error' | tail -1)"
[[ -n "$line" ]] || fail "no status line in the controller's log"
echo "  controller: ${line##*| }"

step "engine: the compose default scene (extruder-live, particle engine) on the same session"
SCENE=extruder-live MODE=max dc up -d --no-deps sim >/dev/null 2>&1 || fail "sim (engine) up"
# the old server's 'finished' event ends the controller (exit 0: compose does not restart it)
sleep 2
dc up -d --no-deps controller >/dev/null 2>&1 || fail "controller up again"
# numba compiles cold in the container, then 2 strain of preshear: ~70 s alone, past 180 s with
# two other engines on the 2 cores
end=$((SECONDS + 300))
until dc logs --no-color sim 2>&1 | grep -q "started: scene 'extruder-live'"; do
  (( SECONDS < end )) || fail "the engine scene did not start within 300 s"
  sleep 2
done
w="$(probe recorder watch --session "$SESSION" --seconds 8 --config /run/secrets/zenoh_recorder)"
echo "  $w"
[[ "$(jget "$w" 'stress >= 2 and commands >= 2 and snapshots >= 1')" == True ]] \
  || fail "engine samples / commands / snapshots do not flow"
shot="${SHEARLOOP_ARTIFACTS:-$here/../test-artifacts}/compose-web-viewer.png"
if [[ -x "$here/../.venv/bin/shearloop" ]] && command -v chromium >/dev/null 2>&1; then
  mkdir -p "$(dirname "$shot")"
  "$here/../.venv/bin/shearloop" screenshot "http://localhost:$VIEWER_PORT/?url=rerun+http://127.0.0.1:$VIEWER_GRPC_PORT/proxy" \
    --out "$shot" --wait 150 --check-viewer || fail "compose web viewer: no particles or plots in Chromium ($shot)"
else
  echo "  skip: Chromium screenshot of the compose viewer (needs chromium and the project's .venv)"
fi

if [[ $short == 0 ]]; then
  step "live swap: profile swap, controller-swap takes over, main exits 0"
  dc --profile swap up -d controller-swap >/dev/null 2>&1
  wait_healthy controller-swap 60
  sleep 4
  w="$(probe recorder watch --session "$SESSION" --seconds 3 --config /run/secrets/zenoh_recorder)"
  echo "  $w"
  st="$(docker inspect -f '{{.State.Status}} {{.State.ExitCode}}' "$(cid controller)")"
  echo "  main controller: $st"
  [[ "$(jget "$w" 'command_sources == ["swap"] and stress > 10')" == True ]] || fail "swap controller not commanding alone"
  [[ "$st" == "exited 0" ]] || fail "main controller did not yield and exit 0"
fi

step "compose stop (SIGTERM): recorder finishes its MCAP"
dc --profile swap stop >/dev/null 2>&1
for s in sim recorder; do
  st="$(docker inspect -f '{{.State.ExitCode}}' "$(cid "$s")")"
  echo "  $s exit code: $st"
done
[[ "$(docker inspect -f '{{.State.ExitCode}}' "$(cid recorder)")" == 0 ]] || fail "recorder did not exit 0"
img="$(docker inspect -f '{{.Config.Image}}' "$(cid recorder)")"
dc --profile swap down --remove-orphans >/dev/null 2>&1
vol="${COMPOSE_PROJECT_NAME//[^a-zA-Z0-9_-]/}_recordings"
step "recorded MCAP (volume $vol)"
m="$(docker run --rm -v "$vol:/rec:ro" --entrypoint python "$img" -c '
import glob, json, collections
from mcap.reader import make_reader
files = sorted(glob.glob("/rec/*.mcap"))
out = {"files": len(files), "topics": {}, "finished": False}
for f in files:
    with open(f, "rb") as fh:
        for schema, channel, msg in make_reader(fh).iter_messages():
            out["topics"][channel.topic] = out["topics"].get(channel.topic, 0) + 1
            if channel.topic.endswith("/events") and b"\"finished\"" in msg.data:
                out["finished"] = True
print(json.dumps(out))')"
echo "  $m"
[[ "$(jget "$m" 'files >= 1 and topics.get("shearloop/'"$SESSION"'/sim/stress", 0) > 50 and topics.get("shearloop/'"$SESSION"'/actuator/ocs", 0) > 50')" == True ]] \
  || fail "recording incomplete"
[[ "$(jget "$m" 'finished')" == True ]] || echo "  note: no 'finished' event in the recording"
step "copy a recording out (docker/README.md's command, as a host user that is not the container's)"
out="$(mktemp -d)"
trap 'cleanup; rm -rf "$out"' EXIT
uid="$(id -u)" gid="$(id -g)"
if [[ $uid == 0 ]]; then uid=12345 gid=12345; chown "$uid:$gid" "$out"; fi  # root could write anywhere
f="$(docker run --rm -v "$vol:/rec:ro" --entrypoint ls "$img" /rec | head -1)"
docker run --rm --user "$uid:$gid" -v "$vol:/rec:ro" -v "$out:/out" --entrypoint cp "$img" "/rec/$f" /out/ \
  || fail "copy-out command failed"
[[ -s "$out/$f" ]] || fail "copied recording $f is empty"
echo "  copied $f ($(stat -c %s "$out/$f") bytes) as uid $uid"
rm -rf "$out"
cleanup
trap - EXIT
step "PASS in $((SECONDS - T0)) s"
