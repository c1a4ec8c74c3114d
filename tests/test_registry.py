"""maritime_sod.registry: the one registry helper, and every registry of the package built on it."""
import pytest

from maritime_sod.registry import HOMES, Registry, UnknownNameError, names


def test_register_get_names_and_mapping_protocol():
    reg = Registry("colour")
    assert reg.register("red", (255, 0, 0)) == (255, 0, 0)
    reg.register("blue", (0, 0, 255))
    assert reg.get("red") == (255, 0, 0) and reg["blue"] == (0, 0, 255)
    assert reg.names() == ["blue", "red"] and len(reg) == 2 and "red" in reg and "green" not in reg
    assert list(reg) == ["red", "blue"]  # iteration keeps registration order, names() is sorted
    assert reg.get("green", None) is None  # Mapping.get with a default
    assert reg.check("red") == "red"
    del reg["red"]
    assert reg.names() == ["blue"]


def test_decorator_registration():
    reg = Registry("filter")

    @reg.register("identity")
    def identity(x):
        return x

    assert reg.get("identity") is identity and identity(3) == 3


def test_one_error_format_for_unknown_names():
    reg = Registry("scale policy", {"none": 1, "dss_v2": 2}, arg="policy", track=False)
    with pytest.raises(ValueError, match=r"^policy: expected one of \['dss_v2', 'none'\], got 'dss_v9'$"):
        reg.get("dss_v9")
    with pytest.raises(KeyError):  # also a KeyError, for mapping code
        reg["dss_v9"]
    with pytest.raises(UnknownNameError, match=r"^method: expected one of"):
        reg.get("x", arg="method")
    with pytest.raises(ValueError, match=r"expected one of \['dss_v2', 'none'\], got \['a'\]"):
        reg.get(["a"])  # unhashable: the same error, no TypeError
    assert str(reg.error(7)) == "policy: expected one of ['dss_v2', 'none'], got 7"


def test_registering_twice_needs_overwrite_and_check_is_applied():
    def only_ints(name, obj):
        if not isinstance(obj, int):
            raise ValueError(f"{name}: expected an int, got {obj!r}")

    reg = Registry("number", {"one": 1}, check=only_ints, track=False)
    with pytest.raises(ValueError, match=r"name: a number named 'one' is already registered \(pass overwrite=True\)"):
        reg.register("one", 11)
    reg.register("one", 11, overwrite=True)
    assert reg["one"] == 11
    with pytest.raises(ValueError, match="two: expected an int, got 'x'"):
        reg.register("two", "x")
    for bad in ("", None, 3):
        with pytest.raises(ValueError, match="name: expected a non-empty str"):
            reg.register(bad, 1)


def test_copy_is_independent():
    reg = Registry("thing", {"a": 1}, track=False)
    other = reg.copy()
    other.register("b", 2)
    assert reg.names() == ["a"] and other.names() == ["a", "b"] and other.kind == "thing"


@pytest.mark.parametrize("kind, expected", [
    ("camera", {"dji_mavic_4k", "trinity_20mp", "trinity_multispectral", "dji_m210_1080p", "dji_m210_4k"}),
    ("scale policy", {"none", "longest_side", "formula", "dss_v1", "dss_v2"}),
    ("dss table", {"dss_v1", "dss_v2"}),
    ("box metric", {"iou", "ios"}),
    ("merge method", {"greedy_nmm", "nmm", "nms", "none"}),
    ("proposer", {"vae", "otsu"}),
    ("detector preset", {"fcos_tiny", "fcos_small", "fcos_resnet18"}),
    ("vae preset", {"paper", "compact"}),
    ("recipe", {"default", "train", "quick", "background"}),
    ("sea condition", {"calm_blue", "calm_green", "choppy_blue", "choppy_turquoise", "greygreen_foam", "glitter",
                       "dark"}),
    ("histogram threshold", {"otsu", "triangle", "yen"}),
    ("smoothing", {"none", "median", "knn"}),
    ("pixel error", {"mse", "glitter"}),
])
def test_every_registry_of_the_package(kind, expected):
    assert set(names(kind)) >= expected
    assert names(kind) == sorted(names(kind))
    assert names(kind.replace(" ", "_")) == names(kind)  # names("scale_policy") works too
    assert kind in HOMES


def test_names_of_an_unknown_kind():
    with pytest.raises(ValueError, match=r"kind: expected one of \[.*'camera'.*\], got 'colours'"):
        names("colours")


def test_module_level_registries_are_registries():
    from maritime_sod.proposers import PROPOSERS
    from maritime_sod.tiling.camera import CAMERAS
    from maritime_sod.tiling.merge import MERGE_METHODS
    from maritime_sod.tiling.scaling import DSS_TABLES, SCALE_POLICIES

    for reg in (PROPOSERS, CAMERAS, MERGE_METHODS, DSS_TABLES, SCALE_POLICIES):
        assert isinstance(reg, Registry)
    with pytest.raises(ValueError, match=r"^proposer: expected one of \['otsu', 'vae'\], got 'thermal'$"):
        PROPOSERS.get("thermal")
