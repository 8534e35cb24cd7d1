# Two commands on a fresh machine: `make demo` (set up, run the main job) and `make test`.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
APT    := libllvm19 libegl1 libegl-mesa0 libgl1 libgles2 libosmesa6
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

# The fast-path tests again with oneDNN and ATen restricted to AVX2 (an AMD EPYC or older Intel):
# on an AVX-512/AMX machine this exercises the fp32 fallbacks that such CPUs take. The generator
# tests run in that pass too, with Dr.Jit's LLVM JIT (TRANSCG_LLVM_TARGET), numpy's SIMD dispatch,
# OpenBLAS and OpenCV held to AVX2 kernels; Embree's ray-triangle kernels cannot be restricted, so on a
# Xeon the renderer is close to an AMD EPYC's, not bit-identical (docs/cpu.md#the-generator-on-every-cpu).
ISA_TESTS := tests/test_cpu.py tests/test_model.py tests/test_infer.py tests/test_fast_winograd.py tests/test_int8.py \
             tests/test_pointnet.py tests/test_detector.py tests/test_train.py
RAY_STAMP := $(VENV)/.installed-ray

.PHONY: setup lint test test-avx2 test-all demo clean standing-job

setup: $(STAMP)

# Re-runs only when pyproject.toml changes; apt packages are installed only when missing.
$(STAMP): pyproject.toml
	@missing=$$(for p in $(APT); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	if [ -n "$$missing" ] && command -v apt-get >/dev/null; then \
	  echo "apt: installing $$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check .

test: $(STAMP)
	$(PY) -m pytest -m "not slow" -q

test-avx2: $(STAMP)
	ONEDNN_MAX_CPU_ISA=AVX2 ATEN_CPU_CAPABILITY=avx2 TRANSCG_LLVM_TARGET=haswell:8:+avx,+avx2,+fma,+f16c \
	  NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR" OPENBLAS_CORETYPE=Haswell OPENCV_CPU_DISABLE=AVX512_SKX,AVX512_CLX \
	  $(PY) -m pytest -m "not slow" -q $(ISA_TESTS) tests/test_generate.py

# the slow tests include the Ray generation test, so the optional Ray extra is installed for them
$(RAY_STAMP): $(STAMP)
	$(PY) -m pip install -q -e '.[test,ray]'
	touch $(RAY_STAMP)

test-all: $(RAY_STAMP)
	$(PY) -m pytest -q

demo: $(STAMP)
	$(PY) scripts/demo.py

# The standing DFNet job (docs/dfnet.md#the-standing-job): resumes the dataset generation, then the
# training, detached from the shell (nice 19, one thread); rerun it to continue. Log: $(STANDING_RUN)/job.log.
STANDING_RUN ?= runs/standing-d435
standing-job: $(STAMP)
	mkdir -p $(STANDING_RUN)
	STANDING_RUN=$(STANDING_RUN) setsid nohup scripts/standing_job.sh >> $(STANDING_RUN)/job.log 2>&1 < /dev/null &
	@echo "standing job started; tail -f $(STANDING_RUN)/job.log"

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache
