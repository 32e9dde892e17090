# The README's two commands. Both install what they need from pyproject.toml + uv.lock first;
# `test` adds the [sim] extra (MetaWorld + MuJoCo), the [lerobot] extra (lerobot writes the
# datasets the LeRobot reader is tested on), the [train] extra (torch, peft, safetensors)
# and the [ray] extra (a local Ray instance for the Ray engine's tests), after
# scripts/system-deps.sh has installed OSMesa and FFmpeg's shared libraries (or said how to).
.PHONY: demo test test-all bench system-deps
OUT ?= fierce-demo
TEST_EXTRAS = --extra sim --extra lerobot --extra train --extra ray

demo:
	bin="$$(scripts/bootstrap.sh)" && "$$bin/fierce" demo --out "$(OUT)"

system-deps:
	scripts/system-deps.sh

test: system-deps
	bin="$$(scripts/bootstrap.sh $(TEST_EXTRAS))" && "$$bin/python" -m pytest

test-all: system-deps  # the default run plus the checks marked slow
	bin="$$(scripts/bootstrap.sh $(TEST_EXTRAS))" && "$$bin/python" -m pytest -m ''

bench:
	bin="$$(scripts/bootstrap.sh)" && "$$bin/python" benchmarks/restore_throughput.py
