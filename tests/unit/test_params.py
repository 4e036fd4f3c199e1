"""Parameter registry: metadata, range rejection, persistence, docs."""

from dataclasses import dataclass

import pytest

from fcu.hal import MemoryStorage
from fcu.params import ParamError, ParamRegistry, param
from gcs_tools.paramdoc import DOC, registry, render


@dataclass
class Demo:
    gain: float = param("DEMO_GAIN", 1.5, "1/s", 0.0, 10.0, "A gain.")
    count: int = param("DEMO_COUNT", 3, "", 0, 10, "A count.", integer=True)
    kind: int = param("DEMO_KIND", 1, "", 0, 2, "A choice.", integer=True, values=((0, "a"), (1, "b")))


def make() -> tuple[ParamRegistry, Demo]:
    reg = ParamRegistry()
    return reg, reg.add_group(Demo(), "Demo")


def test_set_get_and_live_group_update():
    reg, grp = make()
    assert reg.set("DEMO_GAIN", 2.5) == 2.5
    assert grp.gain == 2.5 and reg.get("DEMO_GAIN") == 2.5


@pytest.mark.parametrize(("name", "value", "match"), [
    ("DEMO_GAIN", 11.0, "outside"),
    ("DEMO_GAIN", -0.1, "outside"),
    ("DEMO_GAIN", float("nan"), "not finite"),
    ("DEMO_GAIN", "x", "not a number"),
    ("DEMO_COUNT", 2.5, "integer"),
    ("DEMO_KIND", 2, "not one of"),
    ("NOPE", 1.0, "no such parameter"),
])
def test_rejects_with_reason_and_keeps_value(name, value, match):
    reg, grp = make()
    before = (grp.gain, grp.count, grp.kind)
    with pytest.raises(ParamError, match=match):
        reg.set(name, value)
    assert (grp.gain, grp.count, grp.kind) == before


def test_persistence_round_trip_and_bad_lines():
    reg, _grp = make()
    reg.set("DEMO_GAIN", 7.25)
    reg.set("DEMO_COUNT", 9)
    store = MemoryStorage()
    reg.save(store)
    reg2, grp2 = make()
    assert reg2.load(store) == []
    assert (grp2.gain, grp2.count) == (7.25, 9)
    store.storage_write("params.txt", b"DEMO_GAIN,99\nGARBAGE\nDEMO_COUNT,4\n")
    reg3, grp3 = make()
    problems = reg3.load(store)
    assert len(problems) == 2 and grp3.gain == 1.5 and grp3.count == 4


def test_index_order_is_stable():
    reg, _ = make()
    assert reg.names() == ["DEMO_GAIN", "DEMO_COUNT", "DEMO_KIND"]
    assert reg.name_at(1) == "DEMO_COUNT" and reg.index("DEMO_KIND") == 2


def test_registry_rejects_long_or_duplicate_names():
    @dataclass
    class Long:
        x: float = param("THIS_NAME_IS_TOO_LONG", 1.0, "", 0, 2, "x")

    with pytest.raises(ValueError, match="longer"):
        ParamRegistry().add_group(Long(), "L")
    reg, _ = make()
    with pytest.raises(ValueError, match="twice"):
        reg.add_group(Demo(), "again")


def test_every_vehicle_parameter_is_described():
    reg = registry()
    assert len(reg) > 40
    for name in reg.names():
        m = reg.meta(name)
        assert len(name) <= 16 and name == name.upper()
        assert m.description.endswith(".") and len(m.description) > 10, name
        assert m.min <= m.default <= m.max, name


def test_parameters_doc_is_current():
    assert DOC.read_text() == render(), "run: python -m gcs_tools.paramdoc"
