# The README's two commands. Both install what they need from pyproject.toml + uv.lock first;
# `test` adds the [sim] extra (MetaWorld + MuJoCo), the [lerobot] extra (lerobot writes the
# datasets the LeRobot reader is tested on), the [train] extra (torch, peft, safetensors),
# the [ray] extra (a local Ray instance for the Ray engine's tests) and the [view] extra
# (rerun-sdk, whose reader the viewer's tests read recordings back with), after
# scripts/system-deps.sh has installed OSMesa, FFmpeg's shared libraries and Chromium (or said
# how to).
.PHONY: demo test test-all bench system-deps
OUT ?= fierce-demo
TEST_EXTRAS = --extra sim --extra lerobot --extra train --extra ray --extra view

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
