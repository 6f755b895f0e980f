#!/usr/bin/env bash
# Install what `cargo build --features mpi` and the MPI tests need: OpenMPI (mpirun and
# the library with its headers) and libclang, which the `mpi` crate's bindings are
# generated with. Idempotent and without prompts.
#
#   scripts/install-mpi.sh            # needs root for apt-get (skipped when installed)
set -euo pipefail
export DEBIAN_FRONTEND=noninteractive
as_root() {
    if [ "$(id -u)" = 0 ]; then "$@"; elif command -v sudo >/dev/null; then sudo "$@"; else
        echo "install-mpi: '$*' needs root (run as root or install sudo)" >&2; exit 1
    fi
}
missing=()
for p in openmpi-bin libopenmpi-dev libclang-dev pkg-config; do
    dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
    echo "install-mpi: apt-get install ${missing[*]}"
    as_root apt-get update -q
    as_root apt-get install -y -q "${missing[@]}"
fi
command -v mpirun >/dev/null || { echo "install-mpi: mpirun not found after the install" >&2; exit 1; }
echo "install-mpi: $(mpirun --version 2>/dev/null | head -1)"
