# Sourced by the benchmarks, after they set `here` (their own folder). Sets `repo` (the
# checkout), `target` (cargo's target folder) and `venv` (BENCH_VENV, or the default Python
# environment the bench names as the one argument it sources this with), and defines
# `bench_venv`.
repo="$(cd "$here/../.." && pwd)"
target="${CARGO_TARGET_DIR:-$repo/target}"
venv="${BENCH_VENV:-$HOME/.cache/vcp-bench/$1}"

# `bench_venv DIR IMPORTS PACKAGES...` makes DIR a Python virtual environment in which
# `import IMPORTS` works, installing PACKAGES from PyPI when it does not.
bench_venv() {
    local venv="$1" imports="$2"
    shift 2
    if [ ! -x "$venv/bin/python" ] || ! "$venv/bin/python" -c "import $imports" 2>/dev/null; then
        echo "setting up $venv with $* from PyPI" >&2
        python3 -m venv "$venv"
        "$venv/bin/pip" install --quiet --upgrade pip
        "$venv/bin/pip" install --quiet "$@"
    fi
}
