# The Python client (client/python): its own venv, $DEPS/pyclient, with grpcio and the
# generated stubs (grpcio-tools, from proto/proto/seeswitch/v1/*.proto into
# client/python/seeswitch/v1/, git-ignored), the package installed, and pytest for its tests
# (tests/python_client.rs runs them against a served binary). Sourced by .ci/setup.sh;
# redone only when the pins, the protos or the package's sources change.
PYCLIENT_PINS="setuptools==84.2.1 wheel==0.48.0 grpcio==1.86.0 grpcio-tools==1.86.0 protobuf==7.37.1 pytest==9.2.0 iniconfig==2.3.1 packaging==26.4 pluggy==1.7.0 Pygments==2.21.0 typing_extensions==4.16.0"

pyclient_setup() {
  local venv="$DEPS/pyclient" pkg="$root/client/python" stamp
  stamp="$PYCLIENT_PINS $(cat "$root"/proto/proto/seeswitch/v1/*.proto "$pkg/pyproject.toml" "$pkg"/seeswitch/*.py | sha256sum | cut -d' ' -f1)"
  if [ -x "$venv/bin/python" ] && [ "$(cat "$venv/.seeswitch-stamp" 2>/dev/null)" = "$stamp" ] \
    && [ -f "$pkg/seeswitch/v1/tasks_pb2.py" ]; then
    return 0
  fi
  echo "setup: the Python client ($venv)" >&2
  rm -rf "$venv" "$pkg/seeswitch/v1" "$pkg/build" "$pkg"/*.egg-info
  python3 -m venv "$venv" >&2
  # shellcheck disable=SC2086
  "$venv/bin/pip" install --quiet $PYCLIENT_PINS >&2
  mkdir -p "$pkg/seeswitch/v1"
  "$venv/bin/python" -m grpc_tools.protoc -I "$root/proto/proto" \
    --python_out="$pkg" --grpc_python_out="$pkg" --pyi_out="$pkg" \
    "$root"/proto/proto/seeswitch/v1/*.proto >&2
  echo '"""gRPC stubs generated from proto/proto/seeswitch/v1 by grpcio-tools."""' >"$pkg/seeswitch/v1/__init__.py"
  "$venv/bin/pip" install --quiet --no-deps --no-build-isolation "$pkg" >&2
  rm -rf "$pkg/build" "$pkg"/*.egg-info
  echo "$stamp" >"$venv/.seeswitch-stamp"
}

pyclient_setup
