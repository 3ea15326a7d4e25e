"""The machine-level split of an epoch (bench/native_split.py): samples sorted by the native
function they fell in, given to their stage by time, and summed into the floors."""

import shutil
import subprocess

import pytest

from bench import native_split as ns


@pytest.mark.parametrize("sym,dso,cls", [
    ("_PyEval_EvalFrameDefault", "/root/.pyenv/versions/3.11.7/lib/libpython3.11.so.1.0", "interpreter"),
    ("_PyObject_Malloc", "/usr/lib/libpython3.11.so.1.0", "interpreter"),
    ("ufunc_generic_fastcall", "_multiarray_umath.cpython-311-x86_64-linux-gnu.so", "dispatch"),
    ("PyArray_NewFromDescr_int", "_multiarray_umath.cpython-311-x86_64-linux-gnu.so", "dispatch"),
    ("_int_malloc", "/usr/lib/x86_64-linux-gnu/libc.so.6", "dispatch"),
    ("fetestexcept", "/usr/lib/x86_64-linux-gnu/libm.so.6", "dispatch"),
    ("__strcmp_avx2", "/usr/lib/x86_64-linux-gnu/libc.so.6", "dispatch"),
    ("simple_cast_resolve_descriptors", "_multiarray_umath.cpython-311-x86_64-linux-gnu.so", "dispatch"),
    ("DOUBLE_setitem", "_multiarray_umath.cpython-311-x86_64-linux-gnu.so", "dispatch"),
    ("__memmove_avx_unaligned_erms", "/usr/lib/x86_64-linux-gnu/libc.so.6", "copies"),
    ("_strided_to_contig_size16", "_multiarray_umath.cpython-311-x86_64-linux-gnu.so", "copies"),
    ("_aligned_cast_double_to_cdouble", "_multiarray_umath.cpython-311-x86_64-linux-gnu.so", "copies"),
    ("CDOUBLE_multiply_X86_V3", "_multiarray_umath.cpython-311-x86_64-linux-gnu.so", "arithmetic"),
    ("DOUBLE_pairwise_sum", "_multiarray_umath.cpython-311-x86_64-linux-gnu.so", "arithmetic"),
    ("__sincos_fma", "/usr/lib/x86_64-linux-gnu/libm.so.6", "arithmetic"),
    ("zgemm_kernel_n_HASWELL", "libscipy_openblas64_-32a4b2a6.so", "arithmetic"),
    ("pocketfft::detail::cfftp<double>::pass_all<false, double>", "pypocketfft.cpython-311-x86_64-linux-gnu.so",
     "arithmetic"),
    ("xsf::fresnel", "_special_ufuncs.cpython-311-x86_64-linux-gnu.so", "arithmetic"),
    ("random_standard_normal", "_generator.cpython-311-x86_64-linux-gnu.so", "arithmetic"),
])
def test_symbols_are_sorted_into_their_class(sym, dso, cls):
    assert ns.classify(sym, dso) == cls


def test_samples_go_to_their_stage_and_sum_to_the_floors():
    lines = [
        "  100.0010:      7f2aa350076c _PyEval_EvalFrameDefault (/usr/lib/libpython3.11.so.1.0)",
        "  100.0020:      7f2aa350076c CDOUBLE_multiply_X86_V3+0x1c (/x/_multiarray_umath.cpython-311.so)",
        "  100.0030:      7f2aa350076c CDOUBLE_add_X86_V3 (/x/_multiarray_umath.cpython-311.so)",
        "  100.0040:      7f2aa350076c __memmove_avx_unaligned_erms (/usr/lib/libc.so.6)",
        "  100.0110:      7f2aa350076c ufunc_generic_fastcall (/x/_multiarray_umath.cpython-311.so)",
        "  100.0120:      7f2aa350076c __sin_fma (/usr/lib/libm.so.6)",
        "  100.0500:      7f2aa350076c [unknown] ([unknown])",
        "not a sample line",
    ]
    samples = ns.parse_samples(lines)
    assert len(samples) == 7 and samples[1][1] == "CDOUBLE_multiply_X86_V3"
    counts = ns.split(samples, {"synthesis": [(100.0, 100.005)], "estimation": [(100.01, 100.02)]})
    assert counts["synthesis"] == {"interpreter": 1, "dispatch": 0, "copies": 1, "arithmetic": 2}
    assert counts["estimation"] == {"interpreter": 0, "dispatch": 1, "copies": 0, "arithmetic": 1}
    assert counts["other"]["dispatch"] == 1                  # outside every stage
    out = ns.summarize(counts, {"synthesis": 8.0, "estimation": 2.0}, yardstick_ms=2.0)
    assert out["synthesis"]["arithmetic_ms"] == pytest.approx(4.0)
    assert out["synthesis"]["arithmetic_and_copies_ms"] == pytest.approx(6.0)
    assert out["estimation"]["arithmetic_yardsticks"] == pytest.approx(0.5)
    # the epoch's shares are its samples' (4 + 2), not the mean of the stages' shares
    assert out["epoch"]["shares"]["arithmetic"] == pytest.approx(3 / 6)
    assert out["epoch"]["arithmetic_ms"] == pytest.approx(5.0) and out["epoch"]["yardsticks"] == pytest.approx(5.0)


def _perf_works() -> bool:
    perf = shutil.which("perf")
    if perf is None:
        return False
    probe = subprocess.run([perf, "stat", "-e", "task-clock", "true"], capture_output=True)
    return probe.returncode == 0


@pytest.mark.skipif(not _perf_works(), reason="Linux perf is not installed or not allowed here")
def test_a_real_walk_is_sampled_in_both_stages(tmp_path):
    out = tmp_path / "split.json"
    assert ns.main(["--anchors", "4", "--walk", "4", "--json", str(out)]) == 0
    import json
    run = json.loads(out.read_text())["runs"][0]
    for stage in ("synthesis", "estimation"):
        st = run["stages"][stage]
        assert st["samples"] > 10 and st["cpu_ms"] > 0
        assert sum(st["shares"].values()) == pytest.approx(1.0)
        assert 0 < st["arithmetic_ms"] <= st["arithmetic_and_copies_ms"] < st["cpu_ms"]


def test_the_yardstick_takes_no_page_faults():
    from bench import realtime
    y = realtime.yardstick(repeat=11, warm_s=0.2)
    # the allocator keeps its heap: the FFT's scratch is not faulted in again on every call
    assert y["faults_per_call"] < 1.0
    assert 0 < y["s"] < 1.0 and 0 < y["fresh_s"] < 1.0
