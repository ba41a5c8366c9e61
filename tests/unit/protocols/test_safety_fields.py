"""The safety-field helper and the marks on the params models; finite-only floats in every params model."""

from __future__ import annotations

import math
import re

import pytest
from pydantic import Field, ValidationError

from backend.domain.protocols.base import SAFETY, ProtocolParams, safety_fields, safety_overrides
from backend.domain.protocols.registry import default_registry

REGISTRY = default_registry()
MODELS = sorted({d.Params for d in REGISTRY.all()}, key=lambda m: m.__name__)
#: names that say "safety" (limits, margins, overrides, ceilings, caps of the target or the work rate)
SAFETY_NAME = re.compile(r"limit|margin|override|ceiling|max_target|max_work_rate|vo2_peak|f_max")


class _Demo(ProtocolParams):
    limit_n: float = Field(10.0, json_schema_extra=SAFETY, gt=0, le=100)
    reason: str | None = Field(None, json_schema_extra=SAFETY)
    speed: float = 1.0


def test_helper_lists_marked_fields_and_non_default_values() -> None:
    assert safety_fields(_Demo) == ("limit_n", "reason")
    assert safety_overrides(_Demo()) == []
    assert safety_overrides(_Demo(limit_n=10.0, speed=2.0)) == []
    assert safety_overrides(_Demo(limit_n=5.0, reason="x")) == ["limit_n", "reason"]
    assert _Demo.model_json_schema()["properties"]["limit_n"]["safety"] is True


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.__name__)
def test_fields_named_like_safety_are_marked(model) -> None:  # noqa: ANN001
    """A new field called ..._limit_..., ..._margin..., ..._ceiling... cannot be left unmarked."""
    unmarked = [n for n in model.model_fields if SAFETY_NAME.search(n) and n not in safety_fields(model)]
    assert unmarked == []


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.__name__)
def test_redefined_fields_keep_their_mark(model) -> None:  # noqa: ANN001
    """A subclass that redefines a base's safety field (another default) must mark it again."""
    for base in model.__mro__[1:]:
        if isinstance(base, type) and issubclass(base, ProtocolParams) and base is not ProtocolParams:
            assert set(safety_fields(base)) <= set(safety_fields(model)), base.__name__


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.__name__)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 5e-324, True, False])
def test_every_float_field_refuses_non_finite_subnormal_and_booleans(model, bad) -> None:  # noqa: ANN001
    floats = [n for n, f in model.model_fields.items() if "float" in str(f.annotation)]
    assert floats, model.__name__
    for name in floats:
        with pytest.raises(ValidationError) as err:
            model.model_validate({name: bad})
        assert err.value.errors()[0]["loc"][0] == name


def test_custom_model_is_finite_only() -> None:
    params = REGISTRY.get("vo2_control").Params
    for bad in ({"A": [1.0, math.nan], "B": [0.5], "k": 1}, {"A": [1.0], "B": [math.inf], "k": 1},
                {"A": [1.0], "B": [0.5], "k": 1, "sample_time_s": 0.0}):
        with pytest.raises(ValidationError):
            params.model_validate({"design_model": "custom", "custom_model": bad})
