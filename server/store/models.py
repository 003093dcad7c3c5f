"""Trained models: get, list (by domain, dataset, algorithm), where their weights file is.
The serving path reads only what it needs of a model's row (server/store/adaptations.py,
`model_ref` and `model_config`)."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.store.checks import has_nul
from server.store.tables import Dataset, Model, as_resource, find_row
from shared.training_schemas import ModelOut


def get_model(session: Session, model_id: int) -> ModelOut:
    model = find_row(session, Model, model_id, "model")
    return model_out(model, session.get_one(Dataset, model.dataset_id).name)


def list_models(
    session: Session,
    domain: str | None = None,
    dataset: str | None = None,
    algorithm: str | None = None,
) -> list[ModelOut]:
    if has_nul(domain, dataset, algorithm):
        return []  # matches nothing stored (and Postgres text cannot hold it)
    query = (
        select(Model, Dataset.name).join(Dataset, Dataset.id == Model.dataset_id).order_by(Model.id)
    )
    if domain is not None:
        query = query.where(Model.domain == domain)
    if dataset is not None:
        query = query.where(Dataset.name == dataset)
    if algorithm is not None:
        query = query.where(Model.algorithm == algorithm)
    return [model_out(model, name) for model, name in session.execute(query)]


def model_weights_path(session: Session, model_id: int, checkpoints_dir: Path) -> tuple[Path, str]:
    model = find_row(session, Model, model_id, "model")
    return checkpoints_dir / model.weights_file, model.weights_sha256


def model_out(model: Model, dataset_name: str) -> ModelOut:
    return as_resource(ModelOut, model, dataset=dataset_name, job=model.job_id)
