"""The base every spec model shares: strict keys, finite numbers, a version, small vector types,
and :class:`FieldError` for validators that blame one field of their model."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

SPEC_VERSION = 1

Vec3 = Annotated[
    tuple[float, float, float],
    Field(description="A 3-vector [x, y, z] in metres (or m/s for velocities)."),
]


class FieldError(ValueError):
    """Raised by a model validator to blame one field (``path``, relative to the model).

    Pydantic reports a model validator's error at the model itself; the loader
    (``specs.loading.validation_error``) appends ``path`` so the user reads
    ``obstacles.0.position`` instead of the top level.
    """

    def __init__(self, path: str | int | tuple[str | int, ...], message: str) -> None:
        self.path: tuple[str | int, ...] = path if isinstance(path, tuple) else (path,)
        self.message = message
        super().__init__(message)


class SpecModel(BaseModel):
    """Strict model: unknown keys are errors, numbers are finite, values are validated on assignment."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, frozen=False, allow_inf_nan=False)


class VersionedSpec(SpecModel):
    """A top-level spec file: carries the format version so files outlive the code."""

    spec_version: int = Field(
        default=SPEC_VERSION,
        ge=1,
        le=SPEC_VERSION,
        description="Version of the spec format this file is written for.",
    )
