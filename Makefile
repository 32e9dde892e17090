# The README's two commands. Both install what they need from pyproject.toml + uv.lock first;
# `test` adds the [sim] extra (MetaWorld + MuJoCo), the [lerobot] extra (lerobot writes the
# datasets the LeRobot reader is tested on) and the [train] extra (torch, peft, safetensors).
.PHONY: demo test test-all bench
OUT ?= fierce-demo

demo:
	bin="$$(scripts/bootstrap.sh)" && "$$bin/fierce" demo --out "$(OUT)"

test:
	bin="$$(scripts/bootstrap.sh --extra sim --extra lerobot --extra train)" && "$$bin/python" -m pytest

test-all:  # the default run plus the checks marked slow
	bin="$$(scripts/bootstrap.sh --extra sim --extra lerobot --extra train)" && "$$bin/python" -m pytest -m ''

bench:
	bin="$$(scripts/bootstrap.sh)" && "$$bin/python" benchmarks/restore_throughput.py
