"""Checks of request values that the store's query modules share: text without NUL, a
known domain, a known variant of it. Each raises Invalid naming the field."""

from __future__ import annotations

from server.store.errors import Invalid
from shared.domains import DomainSpec, get_domain


def has_nul(*values: str | None) -> bool:
    """Postgres text cannot hold NUL (SQLite's can): such a name matches nothing stored,
    and free text with one is refused on both backends alike (`check_text`)."""
    return any(value is not None and "\x00" in value for value in values)


def check_text(value: str | None, field: str) -> None:
    if has_nul(value):
        raise Invalid(f"{field}: must not contain the NUL character (U+0000)")


def domain_spec(name: str, field: str = "domain") -> DomainSpec:
    try:
        return get_domain(name)
    except ValueError:
        raise Invalid(f"{field}: unknown domain {name!r}") from None


def check_variant(spec: DomainSpec, variant: int | None, field: str) -> None:
    if variant is None:
        return
    known = {v.id for v in spec.variants}
    if variant not in known:
        raise Invalid(
            f"{field}: unknown variant {variant} for domain {spec.name} "
            f"(known: {min(known)}..{max(known)})"
        )
