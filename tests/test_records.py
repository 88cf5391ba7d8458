"""fast_init and fast_maker: a frozen record made faster is the same object as the dataclass's."""

from __future__ import annotations

import dataclasses
import pickle
from dataclasses import dataclass

import pytest

from autopilot.records import fast_init, fast_maker
from autopilot.tracker import Pose2D, TrackerOutput


@dataclass(frozen=True, slots=True, kw_only=True)
class Plain:
    a: float
    b: str = "x"
    c: float | None = None


@fast_init
@dataclass(frozen=True, slots=True, kw_only=True)
class Fast:
    a: float
    b: str = "x"
    c: float | None = None


def test_the_same_fields_defaults_and_behaviour() -> None:
    f = Fast(a=1.5)
    assert (f.a, f.b, f.c) == (Plain(a=1.5).a, "x", None)
    assert repr(f) == "Fast(a=1.5, b='x', c=None)"
    assert f == Fast(a=1.5, b="x") and hash(f) == hash(Fast(a=1.5))
    assert dataclasses.replace(f, c=2.0) == Fast(a=1.5, c=2.0)
    assert pickle.loads(pickle.dumps(f)) == f
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.a = 2.0  # type: ignore[misc]


def test_the_same_signature() -> None:
    with pytest.raises(TypeError):
        Fast(1.5)  # type: ignore[call-arg]
    with pytest.raises(TypeError):
        Fast(b="y")  # type: ignore[call-arg]
    with pytest.raises(TypeError):
        Fast(a=1.0, d=2.0)  # type: ignore[call-arg]


def test_the_core_records_keep_their_fields() -> None:
    pose = Pose2D(n_m=1.0, e_m=-0.0, yaw_rad=0.5)
    assert dataclasses.astuple(pose) == (1.0, -0.0, 0.5, 0.0)
    out = TrackerOutput(
        speed_mps=1.0,
        yaw_rate_radps=0.1,
        xtrack_m=0.0,
        along_m=2.0,
        wp_dist_m=3.0,
        ref_n_m=4.0,
        ref_e_m=5.0,
        target_bearing_rad=0.2,
        leg_bearing_rad=0.3,
        maneuvering=False,
    )
    assert dataclasses.replace(out, maneuvering=True).maneuvering


def test_refuses_what_it_cannot_copy() -> None:
    with pytest.raises(TypeError):

        @fast_init
        @dataclass(frozen=True, slots=True, kw_only=True)
        class Checked:
            a: float

            def __post_init__(self) -> None:
                pass

    with pytest.raises(TypeError):

        @fast_init
        @dataclass(slots=True, kw_only=True)
        class Mutable:
            a: float

    with pytest.raises(TypeError):

        @fast_init
        @dataclass(frozen=True, slots=True, kw_only=True)
        class Factory:
            a: list[float] = dataclasses.field(default_factory=list)


make_fast = fast_maker(Fast)


def test_the_maker_makes_the_record_the_class_makes() -> None:
    made = make_fast(a=1.5, b="y", c=-0.0)
    built = Fast(a=1.5, b="y", c=-0.0)
    assert type(made) is Fast and isinstance(made, Fast)
    assert (made.a, made.b, made.c) == (1.5, "y", -0.0) and str(made.c) == "-0.0"
    assert made == built and hash(made) == hash(built) and repr(made) == repr(built)
    assert dataclasses.replace(made, c=2.0) == Fast(a=1.5, b="y", c=2.0)
    assert pickle.loads(pickle.dumps(made)) == built
    with pytest.raises(dataclasses.FrozenInstanceError):
        made.a = 2.0  # type: ignore[misc]


def test_the_maker_takes_every_field_by_keyword_and_nothing_else() -> None:
    with pytest.raises(TypeError):
        make_fast(1.5, "y", None)
    with pytest.raises(TypeError):
        make_fast(a=1.5)  # the defaults too
    with pytest.raises(TypeError):
        make_fast(a=1.5, b="y", c=None, d=2.0)


def test_the_maker_of_the_core_records() -> None:
    pose = fast_maker(Pose2D)(n_m=1.0, e_m=-0.0, yaw_rad=0.5, speed_mps=2.0)
    assert pose == Pose2D(n_m=1.0, e_m=-0.0, yaw_rad=0.5, speed_mps=2.0)
    fields = {f.name: float(i) for i, f in enumerate(dataclasses.fields(TrackerOutput))}
    fields["maneuvering"] = True
    assert fast_maker(TrackerOutput)(**fields) == TrackerOutput(**fields)  # type: ignore[arg-type]


def test_the_maker_refuses_what_it_cannot_make() -> None:
    with pytest.raises(TypeError):
        fast_maker(Plain.__mro__[1])  # object: no dataclass
    with pytest.raises(TypeError):

        @dataclass(slots=True, kw_only=True)
        class Mutable:
            a: float

        fast_maker(Mutable)

    @dataclass(frozen=True, slots=True, kw_only=True)
    class Base:
        a: float

    @dataclass(frozen=True, slots=True, kw_only=True)
    class Derived(Base):
        b: float

    with pytest.raises(TypeError):
        fast_maker(Derived)  # a slot layout of two classes: no plain twin
