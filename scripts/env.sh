# Sourced by the quick-start commands (scripts/demo, scripts/test): idempotent set-up.
#
# libtorch comes from the PyPI wheel torch==2.15.0 (the version tch 0.27 is built for),
# installed once into a venv cached outside the clone and reused by every later run.
# The same venv carries numpy / scipy / scikit-learn / mcap for the independent reference
# computations the tests compare against.
#
# Override the cache with PROOOD_CACHE=/some/dir.

PROOOD_TORCH_VERSION="2.15.0"
PROOOD_CACHE="${PROOOD_CACHE:-$HOME/.cache/proood}"
PROOOD_VENV="$PROOOD_CACHE/venv-torch-$PROOOD_TORCH_VERSION"
PROOOD_PY_PACKAGES="torch==$PROOOD_TORCH_VERSION numpy scipy scikit-learn mcap"

proood_setup_venv() {
    local stamp="$PROOOD_VENV/.proood-ready"
    if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$PROOOD_PY_PACKAGES" ]; then
        return 0
    fi
    echo "proood set-up: installing libtorch ($PROOOD_PY_PACKAGES) into $PROOOD_VENV (once; about 5 GB)" >&2
    mkdir -p "$PROOOD_CACHE"
    if [ ! -x "$PROOOD_VENV/bin/python3" ]; then
        python3 -m venv "$PROOOD_VENV" || { echo "proood set-up: python3 -m venv failed" >&2; return 1; }
    fi
    # shellcheck disable=SC2086
    "$PROOOD_VENV/bin/python3" -m pip install --quiet --disable-pip-version-check --no-cache-dir $PROOOD_PY_PACKAGES \
        || { echo "proood set-up: pip install failed (is PyPI reachable?)" >&2; return 1; }
    echo "$PROOOD_PY_PACKAGES" > "$stamp"
}

proood_setup_venv || return 1 2>/dev/null || exit 1

export PATH="$PROOOD_VENV/bin:$PATH"
export LIBTORCH_USE_PYTORCH=1
export PROOOD_PYTHON="$PROOOD_VENV/bin/python3"
