# The MCAP readers the export is checked with (tests/mcap_export.rs): the official Python
# `mcap` reader with its protobuf decoder, Foxglove's own protobuf schemas, and Rerun's SDK
# (its `rerun mcap convert` turns a file into what Rerun shows); and `mcap-ros2-support`, which
# writes the ROS 2 bags the importer is tested on (tests/mcap_import.rs). Their own venv,
# $DEPS/mcaptools (about 0.9 GB, Rerun's viewer included), pinned; redone only when the pins
# change.
MCAPTOOLS_PINS="mcap==1.6.0 mcap-protobuf-support==0.6.0 mcap-ros2-support==0.6.0 foxglove-schemas-protobuf==0.4.0 protobuf==7.37.1 zstandard==0.26.0 lz4==4.4.5 rerun-sdk==0.47.0 attrs==26.1.0 numpy==2.4.6 pillow==13.0.0 psutil==7.2.2 pyarrow==26.0.1 typing_extensions==4.16.0"

mcaptools_setup() {
  local venv="$DEPS/mcaptools"
  if [ -x "$venv/bin/python" ] && [ "$(cat "$venv/.seeswitch-stamp" 2>/dev/null)" = "$MCAPTOOLS_PINS" ]; then
    return 0
  fi
  echo "setup: the MCAP readers ($venv)" >&2
  rm -rf "$venv"
  python3 -m venv "$venv" >&2
  # shellcheck disable=SC2086
  "$venv/bin/pip" install --quiet $MCAPTOOLS_PINS >&2
  echo "$MCAPTOOLS_PINS" >"$venv/.seeswitch-stamp"
}

mcaptools_setup
