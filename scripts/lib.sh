# Shared helpers of skyclock's scripts. Source it: `. "$(dirname "$0")/lib.sh"`.
set -euo pipefail

# The repository root, whatever the caller's working directory.
SKYCLOCK_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export SKYCLOCK_ROOT
# One target directory for every script, test and bench, so nothing is built twice.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$SKYCLOCK_ROOT/target}"

say() { printf '==> %s\n' "$*" >&2; }

# Checks that the Rust toolchain is there; a fresh machine has it and nothing else is needed.
need_toolchain() {
  if ! command -v cargo >/dev/null 2>&1; then
    echo "error: cargo not found; install the Rust toolchain (https://rustup.rs) first" >&2
    exit 1
  fi
}

# Builds the release binaries the scripts run.
build_release() {
  need_toolchain
  say "building release binaries (cargo build --release --locked)"
  (cd "$SKYCLOCK_ROOT" && cargo build --release --locked -p skyclock)
}

SKYCLOCK_BIN="$CARGO_TARGET_DIR/release/skyclock"

# The process set: sources, geometry, correlator, recorder, replay, and the launch script's helper.
SKYCLOCK_SERVICES=(skyclock-source skyclock-geometry skyclock-correlator skyclock-timescale skyclock-recorder skyclock-replay skyclock-ctl)
SKYCLOCK_BIN_DIR="$CARGO_TARGET_DIR/release"

# The bridge between hosts, built only where it is needed (`build_services --with-bridge`):
# it brings zenoh, whose first build takes some 7 minutes on 2 cores.
SKYCLOCK_BRIDGE=skyclock-bridge

# Builds the service binaries and the skyclock CLI (release, in one cargo run): the process
# tests run the services, and the README's examples (tests/tests/readme.rs) call skyclock from
# target/release. With --with-bridge, skyclock-bridge too.
build_services() {
  need_toolchain
  local pkgs=()
  for s in "${SKYCLOCK_SERVICES[@]}" skyclock; do pkgs+=(-p "$s"); done
  if [ "${1:-}" = --with-bridge ]; then pkgs+=(-p "$SKYCLOCK_BRIDGE"); fi
  say "building the services and the CLI (cargo build --release --locked ${pkgs[*]})"
  (cd "$SKYCLOCK_ROOT" && cargo build --release --locked "${pkgs[@]}")
}
