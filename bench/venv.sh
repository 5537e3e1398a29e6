# Sourced by the benchmarks (and deploy/check.sh). Sets `repo` (the checkout), `target`
# (cargo's target folder) and `venv` (BENCH_VENV, or the Python environment named by the one
# argument it is sourced with; none: `venv`), and defines `bench_venv`.
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
target="${CARGO_TARGET_DIR:-$repo/target}"
venv="${BENCH_VENV:-$HOME/.cache/vcp-bench/${1:-venv}}"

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
