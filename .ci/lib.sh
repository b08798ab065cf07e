# Helpers for .ci/setup.d/*.sh (sourced; DEPS is set).

# fetch_wheel NAME VERSION SHA256 -> prints the path of the verified wheel in $DEPS/wheels.
# Downloads only when missing or when its checksum does not match.
fetch_wheel() {
  local name="$1" version="$2" sha="$3" dir="$DEPS/wheels" whl
  mkdir -p "$dir"
  whl=$(ls "$dir"/"${name//-/_}"-"$version"-*.whl 2>/dev/null | head -n1 || true)
  if [ -z "$whl" ] || ! echo "$sha  $whl" | sha256sum -c --status; then
    rm -f "$dir"/"${name//-/_}"-"$version"-*.whl
    python3 -m pip download --quiet --no-deps --only-binary=:all: "$name==$version" -d "$dir" >&2
    whl=$(ls "$dir"/"${name//-/_}"-"$version"-*.whl | head -n1)
  fi
  if ! echo "$sha  $whl" | sha256sum -c --status; then
    echo "setup: $whl does not match the sha256 kept in .ci/setup.d ($sha): refusing to use it" >&2
    return 1
  fi
  echo "$whl"
}

# apt_install PKG... -> installs the Debian packages that are not installed yet.
apt_install() {
  local missing=()
  for p in "$@"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
  [ ${#missing[@]} -eq 0 ] && return 0
  if [ ! -f /var/lib/apt/lists/.seeswitch-updated ]; then
    apt-get update -qq >&2 && touch /var/lib/apt/lists/.seeswitch-updated
  fi
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >&2
}
