#!/usr/bin/env bash
# Fetches what the build needs from PyPI only (no other host is reachable):
#   - MuJoCo 3.17.0's shared library and headers, from the `mujoco==3.17.0` wheel;
#   - gymnasium v5 locomotion models, from the `gymnasium==1.2.3` wheel;
#   - dm_control suite models (humanoid, quadruped, common/*), from `dm-control==1.0.50`.
# Everything lands in deps/ (ignored by git). Re-running is cheap: a stamp file skips work.
# Also installs Debian's libhdf5-dev and pkg-config when they are missing (as root).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
deps="$root/deps"
stamp="$deps/.fetched-v1"

# System libraries from Debian's packages: HDF5 (read by the hdf5-metno crate) and pkg-config.
need=()
dpkg -s libhdf5-dev >/dev/null 2>&1 || need+=(libhdf5-dev)
command -v pkg-config >/dev/null 2>&1 || need+=(pkg-config)
if [ ${#need[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ]; then
        echo "fetch-deps: installing ${need[*]} with apt-get"
        apt-get update -q >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${need[@]}" >/dev/null
    else
        echo "fetch-deps: please install ${need[*]} (sudo apt-get install ${need[*]})" >&2
        exit 1
    fi
fi

if [ -f "$stamp" ]; then exit 0; fi

python="${PYTHON:-python3}"
command -v "$python" >/dev/null || { echo "fetch-deps: python3 with pip is needed to download wheels from PyPI" >&2; exit 1; }
wheels="$deps/wheels"
mkdir -p "$wheels"
echo "fetch-deps: downloading wheels from PyPI into $wheels"
# The mujoco wheel is platform specific; ask for the manylinux x86_64 build explicitly so that
# the download does not depend on the local Python's version.
"$python" -m pip download -q --no-deps --only-binary=:all: \
    --python-version 3.11 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 \
    -d "$wheels" mujoco==3.17.0
"$python" -m pip download -q --no-deps -d "$wheels" gymnasium==1.2.3 dm-control==1.0.50

"$python" - "$wheels" "$deps" <<'PY'
import glob, os, sys, zipfile
wheels, deps = sys.argv[1], sys.argv[2]

def extract(pattern, members, dest_of):
    [whl] = glob.glob(os.path.join(wheels, pattern))
    with zipfile.ZipFile(whl) as z:
        names = [n for n in z.namelist() if any(n.startswith(m) for m in members) and not n.endswith("/")]
        if not names:
            sys.exit(f"fetch-deps: {whl} holds none of {members}")
        for n in names:
            dest = dest_of(n)
            os.makedirs(os.path.dirname(dest), exist_ok=True)
            with z.open(n) as src, open(dest + ".tmp", "wb") as out:
                out.write(src.read())
            os.replace(dest + ".tmp", dest)

mj = os.path.join(deps, "mujoco")
extract("mujoco-3.17.0-*.whl", ["mujoco/libmujoco.so.3.17.0", "mujoco/include/"],
        lambda n: os.path.join(mj, "lib", os.path.basename(n)) if n.endswith(".so.3.17.0")
        else os.path.join(mj, n[len("mujoco/"):]))
link = os.path.join(mj, "lib", "libmujoco.so")
if os.path.lexists(link):
    os.remove(link)
os.symlink("libmujoco.so.3.17.0", link)

gym = os.path.join(deps, "assets", "gymnasium")
extract("gymnasium-1.2.3-*.whl",
        ["gymnasium/envs/mujoco/assets/" + f for f in ("hopper.xml", "half_cheetah.xml", "walker2d_v5.xml")],
        lambda n: os.path.join(gym, os.path.basename(n)))
dmc = os.path.join(deps, "assets", "dm_control")
extract("dm_control-1.0.50-*.whl",
        ["dm_control/suite/humanoid.xml", "dm_control/suite/quadruped.xml", "dm_control/suite/common/"],
        lambda n: os.path.join(dmc, n[len("dm_control/suite/"):]))
for f in glob.glob(os.path.join(dmc, "common", "*.py")):
    os.remove(f)
PY
touch "$stamp"
echo "fetch-deps: MuJoCo in $deps/mujoco, models in $deps/assets"
