# The two commands of the README: `make demo` and `make test`. Both set up and build first (idempotent).
.PHONY: setup demo test bench fuzz format clean

setup:
	@bash scripts/setup.sh

demo: setup
	@bash scripts/demo.sh

test: setup
	@bash scripts/test.sh

bench: setup
	@bash scripts/bench.sh

# 10^6 fuzzed inputs (tests/fuzz_hostile.py); the report goes to output/fuzz/report.json.
fuzz: setup
	@mkdir -p output/fuzz && bash -c 'source scripts/env.sh && python3 tests/fuzz_hostile.py --inputs 1000000 --seed 1 --json output/fuzz/report.json'

# clang-format (C++, .clang-format) and ruff format (Python, ruff.toml) over every tracked file, as tests/test_format.py checks.
format: setup
	@bash -c 'source scripts/env.sh && git ls-files "*.cpp" "*.hpp" "*.h" | xargs clang-format -i --style=file && python3 tests/test_format.py --list-python | xargs ruff format'

clean:
	rm -rf build devel install output
