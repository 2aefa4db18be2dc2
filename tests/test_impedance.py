"""The impedance law C_Zs, against values computed by hand from the paper's equations.

k(v) = min(100, 90 exp(-6 (v - 1)/5) + 10); D(v) = 0.69 exp(-6 (v - 1)/5) + 0.01;
b(v) = min(2 D sqrt(0.0125 k), 0.8). With e = exp(-6 (v - 1)/5):

  |v| = 0:   e = 3.3201  -> k = min(100, 308.8) = 100,   b = min(5.14, 0.8) = 0.8
  |v| = 1:   e = 1       -> k = 100,                      b = min(1.565, 0.8) = 0.8
  |v| = 3.5: e = 0.049787 -> k = 14.48084, D = 0.044353, b = 2 * 0.044353 * 0.425452 = 0.037740
  |v| = 6:   e = 0.0024788 -> k = 10.22309, D = 0.011710, b = 2 * 0.011710 * 0.357478 = 0.0083723
  |v| = 10:  e = 2.04e-5 -> k = 10.00184, D = 0.0100141, b = 2 * 0.0100141 * 0.353579 = 0.0070817
"""

from __future__ import annotations

import pytest

from dyrac.loop.impedance import ImpedanceLaw

HAND = [(0.0, 100.0, 0.8), (1.0, 100.0, 0.8), (3.5, 14.48084, 0.037740),
        (6.0, 10.22309, 0.0083723), (10.0, 10.00184, 0.0070817)]


@pytest.mark.parametrize("speed,k,b", HAND)
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_adaptive_law_matches_hand_values(speed, k, b, sign):
    law = ImpedanceLaw("A")
    k_got, b_got = law(sign * speed)
    assert k_got == pytest.approx(k, rel=2e-6)
    assert b_got == pytest.approx(b, rel=2e-5)


def test_adaptive_is_stiff_slow_and_soft_fast():
    law = ImpedanceLaw("A")
    ks = [law(v)[0] for v in (0.5, 1.5, 2.5, 4.0, 10.0)]
    assert ks == sorted(ks, reverse=True)
    assert law(0.5)[0] == 100.0 and law(10.0)[0] < 10.01


@pytest.mark.parametrize("mode,k,b", [("H", 100.0, 0.8), ("L", 10.0, 0.01)])
@pytest.mark.parametrize("speed", [0.0, 3.5, -10.0])
def test_fixed_modes_ignore_speed(mode, k, b, speed):
    assert ImpedanceLaw(mode)(speed) == (k, b)


def test_unknown_mode_is_rejected():
    with pytest.raises(ValueError, match="unknown mode"):
        ImpedanceLaw("X")


# -- the law objects -------------------------------------------------------------------------
import math  # noqa: E402

import numpy as np  # noqa: E402

from dyrac.harness.config import ConfigError, load_config  # noqa: E402
from dyrac.harness.parts import law_from  # noqa: E402
from dyrac.loop.impedance import ImpedanceParams, PeakHoldLaw, make_law  # noqa: E402


def test_peak_hold_softens_at_once_and_stiffens_with_its_decay():
    law = PeakHoldLaw(ImpedanceParams(hold_decay=0.2))
    paper = make_law("A")
    dt = 0.001
    s = law.start(0.0)
    s, k, _ = law.update(s, 8.0, dt)  # the handle speeds up: soft in the same cycle
    assert k == paper(8.0)[0]
    # then it stops dead: the held speed falls as exp(-t / 0.2 s), the tool stays soft a while
    ks = []
    for _ in range(200):
        s, k, _ = law.update(s, 0.0, dt)
        ks.append(k)
    assert s == pytest.approx(8.0 * math.exp(-0.2 / 0.2), rel=1e-9)
    assert ks[49] == pytest.approx(paper(8.0 * math.exp(-0.05 / 0.2))[0], rel=1e-9)
    assert ks[0] < 11.0 and paper(0.0)[0] == 100.0  # the paper's law would be stiff at once
    assert ks == sorted(ks)


def test_laws_compute_the_same_on_floats_and_arrays():
    """Bit for bit, on any CPU: the numpy batch engine, the bus path and the compiled engine
    share these formulas (numpy's own vector exp differs from the C library's in the last bit
    on a few per cent of arguments on AVX-512 machines)."""
    speeds = np.linspace(-12.0, 12.0, 20001)
    for law in (make_law("H"), make_law("L"), make_law("A"), make_law("A", law="peak_hold")):
        st = law.start(speeds)
        s_arr, k_arr, b_arr = law.update(st, speeds, 0.001)
        k_arr, b_arr = np.broadcast_to(k_arr, speeds.shape), np.broadcast_to(b_arr, speeds.shape)
        differ = [v for i, v in enumerate(speeds.tolist())
                  if law.update(law.start(v), v, 0.001)[1:] != (k_arr[i], b_arr[i])]
        assert not differ, f"{law.name}: {len(differ)} speeds differ, e.g. {differ[:3]}"


def test_the_law_is_chosen_by_name_and_parameters_in_the_configuration():
    law = law_from(load_config(None, {"impedance.law": "peak_hold", "impedance.hold_decay": 0.5}))
    assert law.describe()["law"] == "peak_hold" and law.describe()["hold_decay"] == 0.5
    assert law_from(load_config(None, {"impedance.law": "peak_hold"}), "H").describe()["law"] == "fixed"
    with pytest.raises(ConfigError, match="impedance.law: must be one of"):
        load_config(None, {"impedance.law": "cubic"})
    with pytest.raises(ConfigError, match="impedance.hold_decay"):
        load_config(None, {"impedance.hold_decay": 0.0})
    with pytest.raises(ValueError, match="unknown impedance law"):
        make_law("A", law="cubic")
