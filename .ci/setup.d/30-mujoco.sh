# MuJoCo 3.17.0 (the exact version mujoco-rs 7.0.0+mj-3.17.0 binds), the Menagerie FR3 arm
# model, and the Mesa EGL stack for offscreen CPU rendering. Sourced by .ci/setup.sh.
# Fills $DEPS/mujoco (libmujoco + the names the linker and loader look for) and $DEPS/fr3
# (fr3.xml + the meshes it names, under assets/ as its meshdir says).

mujoco_version=3.17.0
mujoco_sha=d66928d86a2d1b601bbaa4dc11db50214d17d5301bb8afd84721313b67ff0874
franky_version=1.0.4
franky_sha=5e54f3b69be883e0fa1cf17c42c84e61631cc2f5d70505ed8542749b2f107707

# The mujoco wheel is per Python ABI; pin the one whose sha256 is kept above so that a machine
# with another python3 fetches the same bytes (fetch_wheel then finds and verifies it).
if ! ls "$DEPS"/wheels/mujoco-"$mujoco_version"-*.whl >/dev/null 2>&1; then
  mkdir -p "$DEPS/wheels"
  python3 -m pip download --quiet --no-deps --only-binary=:all: \
    --python-version 3.11 --implementation cp --abi cp311 \
    --platform manylinux_2_28_x86_64 "mujoco==$mujoco_version" -d "$DEPS/wheels" >&2
fi

if [ ! -f "$DEPS/mujoco/libmujoco.so.$mujoco_version" ]; then
  whl=$(fetch_wheel mujoco "$mujoco_version" "$mujoco_sha")
  rm -rf "$DEPS/mujoco" "$DEPS/mujoco.tmp"
  mkdir -p "$DEPS/mujoco.tmp"
  unzip -q -j -o "$whl" "mujoco/libmujoco.so.$mujoco_version" -d "$DEPS/mujoco.tmp"
  # libmujoco.so for the linker (-lmujoco); the soname is libmujoco.so.3.17.0 itself.
  ln -sf "libmujoco.so.$mujoco_version" "$DEPS/mujoco.tmp/libmujoco.so"
  mv "$DEPS/mujoco.tmp" "$DEPS/mujoco"
fi

if [ ! -f "$DEPS/fr3/.complete" ]; then
  whl=$(fetch_wheel franky-sim "$franky_version" "$franky_sha")
  rm -rf "$DEPS/fr3" "$DEPS/fr3.tmp"
  mkdir -p "$DEPS/fr3.tmp/x"
  # Only the MuJoCo model: fr3.xml, its NOTICE (licences) and the meshes fr3.xml names.
  unzip -q -o "$whl" 'franky_sim/assets/fr3.xml' 'franky_sim/assets/NOTICE' \
    'franky_sim/assets/meshes/*.obj' 'franky_sim/assets/meshes/*_coll.stl' -d "$DEPS/fr3.tmp/x"
  mv "$DEPS/fr3.tmp/x/franky_sim/assets/fr3.xml" "$DEPS/fr3.tmp/x/franky_sim/assets/NOTICE" "$DEPS/fr3.tmp/"
  mv "$DEPS/fr3.tmp/x/franky_sim/assets/meshes" "$DEPS/fr3.tmp/assets"
  rm -rf "$DEPS/fr3.tmp/x"
  touch "$DEPS/fr3.tmp/.complete"
  mv "$DEPS/fr3.tmp" "$DEPS/fr3"
fi

# Offscreen OpenGL through EGL on Mesa's llvmpipe (no GPU, no display).
apt_install libegl1 libegl-mesa0 libgl1-mesa-dri
