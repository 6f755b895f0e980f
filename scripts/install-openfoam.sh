#!/usr/bin/env bash
# Install OpenFOAM v1912 (Debian packages), the headers and wmake from Debian's source
# package of the same version, and build foamdem's OpenFOAM solver (openfoam-case/solver)
# against the installed libraries. Idempotent and without prompts: a re-run with
# everything in place takes seconds. Prints where the solver is.
#
#   scripts/install-openfoam.sh            # needs root for apt-get (skipped when installed)
#
# Environment: FOAMDEM_OPENFOAM_SRC  where the source package goes (default /opt/foamdem,
#              or ~/.cache/foamdem when not root)
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
if [ "$(id -u)" = 0 ]; then default_src=/opt/foamdem; else default_src="$HOME/.cache/foamdem"; fi
src_parent="${FOAMDEM_OPENFOAM_SRC:-$default_src}"
out="$root/target/openfoam"
export DEBIAN_FRONTEND=noninteractive

as_root() {
    if [ "$(id -u)" = 0 ]; then "$@"; elif command -v sudo >/dev/null; then sudo "$@"; else
        echo "install-openfoam: '$*' needs root (run as root or install sudo)" >&2; exit 1
    fi
}

# 1. binaries and libraries, and the compiler toolchain wmake needs
missing=()
for p in openfoam libopenfoam g++ make dpkg-dev; do
    dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
    echo "install-openfoam: apt-get install ${missing[*]}"
    as_root apt-get update -q
    as_root apt-get install -y -q --no-install-recommends "${missing[@]}"
fi
# decomposePar comes with openfoam, mpirun with its dependency mpi-default-bin (OpenMPI):
# coupling.openfoam_processes > 1 needs both
for tool in blockMesh decomposePar mpirun; do
    command -v "$tool" >/dev/null || { echo "install-openfoam: $tool not on PATH after the install" >&2; exit 1; }
done
version="$(dpkg-query -W -f='${Version}' libopenfoam)"
upstream="${version%%-*}"            # e.g. 1912.200626
case "$upstream" in 1912.*) ;; *) echo "install-openfoam: libopenfoam $version is not v1912" >&2; exit 1;; esac

# 2. the source package of the same version (headers, wmake)
src="$src_parent/openfoam-$upstream"
if [ ! -f "$src/src/OpenFOAM/Make/files" ]; then
    list=/etc/apt/sources.list.d/foamdem-deb-src.sources
    if ! apt-get source --print-uris -q "openfoam=${version%+b*}" >/dev/null 2>&1; then
        # deb-src for the Debian mirror already configured for binaries
        mirror="$(grep -h -m1 -E '^URIs:.*debian/?$' /etc/apt/sources.list.d/*.sources 2>/dev/null | awk '{print $2}')"
        suite="$(. /etc/os-release && echo "$VERSION_CODENAME")"
        [ -n "$mirror" ] || mirror=http://deb.debian.org/debian
        echo "install-openfoam: enabling deb-src ($mirror $suite) in $list"
        printf 'Types: deb-src\nURIs: %s\nSuites: %s\nComponents: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n' \
            "$mirror" "$suite" | as_root tee "$list" >/dev/null
        as_root apt-get update -q
    fi
    mkdir -p "$src_parent"
    echo "install-openfoam: apt-get source openfoam=${version%+b*} into $src_parent"
    (cd "$src_parent" && apt-get source -q "openfoam=${version%+b*}" 2>&1 | grep -v '^W: Download is performed unsandboxed' || true)
    [ -f "$src/src/OpenFOAM/Make/files" ] || { echo "install-openfoam: source not found at $src" >&2; exit 1; }
fi

# 3. the build environment: headers from the source, libraries from the package
export WM_PROJECT=OpenFOAM WM_PROJECT_VERSION=v1912 WM_PROJECT_DIR="$src"
export WM_DIR="$src/wmake" WM_ARCH=linux64 WM_ARCH_OPTION=64 WM_COMPILER=Gcc WM_COMPILER_TYPE=system
export WM_COMPILE_OPTION=Opt WM_PRECISION_OPTION=DP WM_LABEL_SIZE=32 WM_LABEL_OPTION=Int32
export WM_OPTIONS=linux64GccDPInt32Opt WM_MPLIB=dummy WM_NCOMPPROCS="$(nproc)"
export FOAM_SRC="$src/src" FOAM_LIBBIN=/usr/lib FOAM_APPBIN=/usr/bin
export FOAM_USER_APPBIN="$out/bin" FOAM_USER_LIBBIN="$out/lib" FOAM_EXT_LIBBIN=/usr/lib
export PATH="$WM_DIR:$PATH"
mkdir -p "$FOAM_USER_APPBIN" "$FOAM_USER_LIBBIN"

# 4. wmake's own tools and the lnInclude folders of the libraries the solver includes
if [ ! -x "$WM_PROJECT_DIR/platforms/tools/linux64Gcc/wmkdepend" ]; then
    echo "install-openfoam: building wmake tools"
    (cd "$WM_DIR/src" && ./Allmake >/dev/null)
fi
for lib in OpenFOAM OSspecific/POSIX finiteVolume meshTools; do
    wmakeLnInclude -u "$FOAM_SRC/$lib" >/dev/null 2>&1
done

# 5. the solver
echo "install-openfoam: wmake openfoam-case/solver"
(cd "$root/openfoam-case/solver" && wmake -s 2>&1 | grep -v -E '^(wmake|    )' || true)
solver="$FOAM_USER_APPBIN/foamdemFoam"
[ -x "$solver" ] || { echo "install-openfoam: build failed (no $solver)" >&2; exit 1; }
share="$(dirname "$(dpkg -L libopenfoam openfoam | grep -m1 '/etc/controlDict$')")"
share="${share%/etc}"
printf 'FOAMDEM_OPENFOAM_SOLVER=%s\nWM_PROJECT_DIR=%s\n' "$solver" "$share" > "$out/env"
echo "install-openfoam: solver $solver (WM_PROJECT_DIR=$share at run time; written to $out/env)"
