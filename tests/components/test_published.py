"""The published parameter sets: every entry reads, converts and checks against its model."""
import math

import pytest

from washlab.components.errors import ModelInputError
from washlab.components.published import published, published_entries
from washlab.components.registry import get_model
from washlab.components.laws.feet import foot_elastic


@pytest.mark.parametrize("set_name,entry", published_entries())
def test_every_published_entry_is_complete_and_inside_bounds(set_name, entry):
    p = published(set_name, entry)
    spec = get_model(p.family, p.model)
    assert set(p.params) == set(spec.param_names)
    for name, value in p.params.items():
        # bounds that scale with the data: the published value is one the model can take
        # (the range its bounds reach); a fit checks its own data's bounds
        lo, hi = spec.param(name).limits
        assert lo <= value <= hi, name


def test_values_in_si():
    # Table 5: k_s = 2.9 N/mm, z0 = 110 mm; Table 7: K_x' (lower) = 28 Nm/deg
    s = published("table_5", "strut_spring").params
    assert s == {"k_s": pytest.approx(2900.0), "z0": pytest.approx(0.110)}
    b = published("table_7", "bushing_lower").params
    assert b["K_x"] == pytest.approx(28.0 * 180 / math.pi)
    # Table 7 foot: its K(z) (docs/paper-readings.md) carries about 180 N at 0.28 mm
    f = published("table_7", "foot").params
    assert foot_elastic(0.28e-3, **{k: f[k] for k in ("k0", "k1", "k2", "k3")}) == pytest.approx(200, rel=0.15)


def test_unknown_names_and_wrong_units_name_the_file(tmp_path):
    with pytest.raises(ModelInputError, match="no published set 'table_9'"):
        published("table_9", "x")
    bad = tmp_path / "bad.toml"
    bad.write_text('[s.e]\nfamily = "strut_damper"\nmodel = "coulomb"\nF0 = { value = 2, unit = "N/mm" }\n')
    with pytest.raises(ModelInputError, match="bad.toml.*F0.*'N/m'.*'N'"):
        published("s", "e", path=bad)
