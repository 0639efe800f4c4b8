# Shared by tools/demo and tools/test: install what is missing, quietly.
# Debian 12 packages (apt) and the Python oracles (pip, PyPI).

# Packages the build needs: OpenVDB 10 (+ Boost headers it requires), HDF5,
# and libclang for bindgen.
BUILD_PACKAGES=(libopenvdb-dev libboost-dev libhdf5-dev libclang-dev clang pkg-config)
# Independent readers the tests use: pyopenvdb for /usr/bin/python3,
# vdb_print, h5dump.
TEST_PACKAGES=(python3-openvdb python3-numpy libopenvdb-tools hdf5-tools openexr openimageio-tools)
# The `mpi` cargo feature (docs/mpi.md): OpenMPI 4.1 to build against, and
# mpirun for tests/mpi.rs.
MPI_PACKAGES=(libopenmpi-dev openmpi-bin)

as_root() {
    if [ "$(id -u)" = 0 ]; then "$@"; else sudo "$@"; fi
}

install_debian() {
    local missing=()
    for p in "$@"; do
        dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
    done
    if [ ${#missing[@]} -gt 0 ]; then
        echo "installing Debian packages: ${missing[*]}"
        as_root apt-get update -qq
        DEBIAN_FRONTEND=noninteractive as_root apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
    fi
}

# The Python that runs yt (the machine's python3, not Debian's, which
# only carries pyopenvdb).
PYTHON=${PYTHON:-python3}

install_python_oracles() {
    # pip is quick when everything pinned is already there.
    echo "checking Python oracles in $("$PYTHON" -c 'import sys; print(sys.prefix)')"
    "$PYTHON" -m pip install -q --disable-pip-version-check --root-user-action=ignore -r tools/oracles/requirements.txt
}
