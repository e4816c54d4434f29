"""The base every spec model shares: strict keys, a version, small vector types."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

SPEC_VERSION = 1

Vec3 = Annotated[
    tuple[float, float, float],
    Field(description="A 3-vector [x, y, z] in metres (or m/s for velocities)."),
]


class SpecModel(BaseModel):
    """Strict model: unknown keys are errors, values are validated on assignment."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False)


class VersionedSpec(SpecModel):
    """A top-level spec file: carries the format version so files outlive the code."""

    spec_version: int = Field(
        default=SPEC_VERSION,
        ge=1,
        le=SPEC_VERSION,
        description="Version of the spec format this file is written for.",
    )
