"""Collector policies: create (weights checked as safetensors), get, list, their weights."""

from __future__ import annotations

import base64
import binascii
import hashlib

import safetensors
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.db import begin_write
from server.store.checks import check_text, check_variant, domain_spec
from server.store.errors import Invalid, NotFound
from server.store.tables import Policy, as_resource, find_row, utc_now
from shared.schemas import PolicyIn, PolicyOut


def create_policy(session: Session, request: PolicyIn) -> int:
    spec = domain_spec(request.domain)
    check_variant(spec, request.variant, "variant")
    check_text(request.name, "name")
    weights = _decode_weights(request.weights)
    begin_write(session)
    policy = Policy(
        **request.model_dump(exclude={"weights"}),
        weights=weights,
        weights_bytes=len(weights),
        weights_sha256=hashlib.sha256(weights).hexdigest(),
        created=utc_now(),
    )
    session.add(policy)
    session.commit()
    return policy.id


def _decode_weights(encoded: str) -> bytes:
    try:
        weights = base64.b64decode(encoded, validate=True)
    except (binascii.Error, ValueError) as error:
        raise Invalid(f"weights: not valid base64 ({error})") from None
    try:
        tensors = safetensors.deserialize(weights)
    except Exception as error:  # SafetensorError, or others on odd bytes
        raise Invalid(f"weights: not a valid safetensors file ({error})") from None
    if not tensors:
        raise Invalid("weights: the safetensors file holds no tensors")
    return weights


def get_policy(session: Session, policy_id: int) -> PolicyOut:
    return _policy_out(find_row(session, Policy, policy_id, "policy"))


def list_policies(session: Session, domain: str | None = None) -> list[PolicyOut]:
    query = select(Policy).order_by(Policy.id)
    if domain is not None:
        domain_spec(domain)
        query = query.where(Policy.domain == domain)
    return [_policy_out(policy) for policy in session.scalars(query)]


def get_policy_weights(session: Session, policy_id: int) -> bytes:
    weights = session.scalar(select(Policy.weights).where(Policy.id == policy_id))
    if weights is None:
        raise NotFound(f"policy: no policy with id {policy_id}")
    return weights


def _policy_out(policy: Policy) -> PolicyOut:
    return as_resource(PolicyOut, policy)
