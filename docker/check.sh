#!/usr/bin/env bash
# make docker-check: build the image and run it, end to end (tracker issue 21).
#
#  1. builds the Dockerfile (docker where a Docker daemon answers, else podman with runc) on the
#     official python image, or on localhost/bookworm-py:base (docker/bootstrap-base.sh, made once
#     from Debian's packages) where the official image cannot be pulled;
#  2. runs `python papers/tdm_iclr18/train.py --help` and a smoke TDM run in the container
#     (--network none), the run folder written to the host folder OUT mounted at /runs, and checks
#     config.json, metrics.csv and status.json (state done) there on the host;
#  3. renders one task image with MUJOCO_GL=egl in the container (then osmesa if egl fails) into OUT.
#
# Settings (environment): IMAGE (thesis-repro), ENGINE (docker or podman), BASE (an image; default:
# the Dockerfile's own when it can be pulled, else the bootstrapped one), OUT (runs-docker/check-DATE).
# The host's pip settings (PIP_* variables and `pip config`) go to the build as build arguments; a
# local index, wheel folder, certificate or constraints file among them is mounted read-only at the
# same path (podman; docker cannot mount in a build and drops them). They are not in the image's
# environment (only in its build history). PIP_KEYS: which settings go (default: index-url
# extra-index-url find-links trusted-host cert constraint default-timeout; PIP_KEYS= none).
set -euo pipefail
cd "$(dirname "$0")/.."

IMAGE=${IMAGE:-thesis-repro}
OFFICIAL=$(sed -n 's/^ARG BASE=//p' Dockerfile | head -n 1)
BOOTSTRAPPED=localhost/bookworm-py:base
OUT=${OUT:-runs-docker/check-$(date +%Y%m%d-%H%M%S)}

say() { printf '\n== %s\n' "$*"; }

# --- the engine -------------------------------------------------------------------------------
if [ -z "${ENGINE:-}" ]; then
    if command -v docker >/dev/null && docker info >/dev/null 2>&1; then
        ENGINE=docker
    elif command -v podman >/dev/null; then
        ENGINE="podman --runtime ${PODMAN_RUNTIME:-runc}"
    else
        echo "docker-check: no Docker daemon answers and podman is not installed" \
             "(Debian: apt-get install podman runc debootstrap)" >&2
        exit 1
    fi
fi
case $ENGINE in
    podman*) if [ -z "${CONTAINERS_CONF:-}" ] && [ ! -f /etc/containers/containers.conf ]; then
                 export CONTAINERS_CONF=$PWD/docker/containers.conf
             fi ;;
esac
export ENGINE
read -r -a engine <<<"$ENGINE"
say "engine: $ENGINE ($("${engine[@]}" --version))${CONTAINERS_CONF:+, CONTAINERS_CONF=$CONTAINERS_CONF}"

# --- the base ---------------------------------------------------------------------------------
if [ -z "${BASE:-}" ]; then
    if "${engine[@]}" image inspect "$OFFICIAL" >/dev/null 2>&1 \
            || timeout 120 "${engine[@]}" pull "$OFFICIAL" >/dev/null 2>&1; then
        BASE=$OFFICIAL
    else
        echo "base: $OFFICIAL cannot be pulled; using $BOOTSTRAPPED"
        BASE=$BOOTSTRAPPED
        docker/bootstrap-base.sh "$BASE"
    fi
fi
say "base: $BASE"

# --- the host's pip settings ------------------------------------------------------------------
pip_cmd=$(command -v pip3 || command -v pip || true)
pip_config=$([ -z "$pip_cmd" ] || "$pip_cmd" config list 2>/dev/null || true)
pip_setting() {  # a pip setting as pip reads it here: its PIP_* variable, else pip's configuration files
    local var
    var=PIP_$(echo "$1" | tr 'a-z-' 'A-Z_')
    if [ -n "${!var:-}" ]; then echo "${!var}"; return; fi
    sed -n "s/^global\.$1='\(.*\)'\$/\1/p" <<<"$pip_config" | tail -n 1
}
local_path() {  # the host path of a file:// URL or absolute path, empty for anything else
    case $1 in file://*) echo "${1#file://}" ;; /*) echo "$1" ;; esac
}
mount_root() {  # what to mount for a local path: a PEP 503 index folder's parent (its files may lie beside it)
    local p=${1%/}
    if [ "$(basename "$p")" = simple ]; then dirname "$p"; else echo "$p"; fi
}
build_args=()
mounts=()
dropped=()
read -r -a keys <<<"${PIP_KEYS-index-url extra-index-url find-links trusted-host cert constraint default-timeout}"
for key in "${keys[@]}"; do
    value=$(pip_setting "$key")
    [ -n "$value" ] || continue
    kept=()
    for item in $value; do
        path=$(local_path "$item")
        if [ -z "$path" ]; then
            kept+=("$item")
        elif [ ! -e "$path" ]; then
            dropped+=("$key $item (not on this machine)")
        elif [ "${engine[0]}" = podman ]; then
            root=$(mount_root "$path")
            case " ${mounts[*]} " in *" $root:$root:ro "*) ;; *) mounts+=(-v "$root:$root:ro") ;; esac
            kept+=("$item")
        else
            dropped+=("$key $item (a local path; docker build cannot mount it)")
        fi
    done
    [ ${#kept[@]} -eq 0 ] || build_args+=(--build-arg "PIP_$(echo "$key" | tr 'a-z-' 'A-Z_')=${kept[*]}")
done
say "pip settings passed to the build: ${build_args[*]:-none}${mounts:+ (mounted: ${mounts[*]})}"
[ ${#dropped[@]} -eq 0 ] || printf '   not passed: %s\n' "${dropped[@]}"

# --- build ------------------------------------------------------------------------------------
ignore=()
[ "${engine[0]}" != podman ] || ignore=(--ignorefile docker/dockerignore)
say "build: $ENGINE build --network host ${ignore[*]} --build-arg BASE=$BASE -t $IMAGE ."
start=$(date +%s)
"${engine[@]}" build --network host "${ignore[@]}" --build-arg "BASE=$BASE" \
    --build-arg "GIT_COMMIT=$(git rev-parse HEAD 2>/dev/null || echo unknown)" \
    "${build_args[@]}" "${mounts[@]}" -t "$IMAGE" .
build_s=$(($(date +%s) - start))
size=$("${engine[@]}" image inspect --format '{{.Size}}' "$IMAGE")
say "build time: ${build_s} s; image $IMAGE: $((size / 1000000)) MB ($size bytes) on $BASE"
"${engine[@]}" images "$IMAGE"

# --- run --------------------------------------------------------------------------------------
mkdir -p "$OUT"
host_out=$(cd "$OUT" && pwd)
run=("${engine[@]}" run --rm --network none -v "$host_out:/runs")

say "$ENGINE run $IMAGE python papers/tdm_iclr18/train.py --help"
"${run[@]}" "$IMAGE" python papers/tdm_iclr18/train.py --help >"$host_out/help.txt"
head -n 12 "$host_out/help.txt"

say "$ENGINE run -v $host_out:/runs $IMAGE python papers/tdm_iclr18/train.py --budget smoke --runs-root /runs"
start=$(date +%s)
"${run[@]}" "$IMAGE" python papers/tdm_iclr18/train.py --budget smoke --runs-root /runs 2>&1 | tee "$host_out/smoke.log"
smoke_s=$(($(date +%s) - start))
status=$(find "$host_out" -name status.json -print | head -n 1)
[ -n "$status" ] || { echo "docker-check: FAILED: no status.json under $host_out" >&2; exit 1; }
run_dir=$(dirname "$status")
for f in config.json metrics.csv status.json; do
    [ -s "$run_dir/$f" ] || { echo "docker-check: FAILED: $run_dir/$f missing" >&2; exit 1; }
done
state=$(python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["state"])' "$status")
[ "$state" = "done" ] || { echo "docker-check: FAILED: $status says $state" >&2; exit 1; }
say "smoke run: ${smoke_s} s; its final line: $(tail -n 1 "$host_out/smoke.log")"
echo "run folder on the host: $run_dir (state $state, $(($(wc -l <"$run_dir/metrics.csv") - 1)) metrics rows)"
ls "$run_dir"

# --- rendering --------------------------------------------------------------------------------
render=none
for gl in egl osmesa; do
    say "$ENGINE run -e MUJOCO_GL=$gl $IMAGE python -m common.tasks show reacher7dof --out /runs/render-$gl --steps 0"
    if "${run[@]}" -e "MUJOCO_GL=$gl" "$IMAGE" \
            python -m common.tasks show reacher7dof --out "/runs/render-$gl" --steps 0 \
            && [ -s "$host_out/render-$gl/reacher7dof.png" ]; then
        render=$gl
        break
    fi
    echo "rendering with MUJOCO_GL=$gl failed"
done
[ "$render" != none ] || { echo "docker-check: FAILED: no MUJOCO_GL backend renders in the container" >&2; exit 1; }

say "docker-check: OK"
echo "engine $ENGINE, base $BASE, build ${build_s} s, image $((size / 1000000)) MB"
echo "smoke run ${smoke_s} s -> $run_dir"
echo "rendering: MUJOCO_GL=$render -> $host_out/render-$render/reacher7dof.png"
