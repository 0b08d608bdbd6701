"""model kind "error" is "combined" (one name for the N_sim + N_err model, docs/glossary.md)

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-17 10:20:00
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _rename(old: str, new: str) -> None:
    op.execute(f"UPDATE models SET kind = '{new}' WHERE kind = '{old}'")
    if op.get_bind().dialect.name == "sqlite":  # the kind inside the stored params (JSON text) of records and jobs
        op.execute(
            f"UPDATE models SET params = json_set(params, '$.kind', '{new}') "
            f"WHERE json_extract(params, '$.kind') = '{old}'"
        )
        op.execute(
            f"UPDATE jobs SET params = json_set(params, '$.kind', '{new}') "
            f"WHERE kind = 'model' AND json_extract(params, '$.kind') = '{old}'"
        )


def upgrade() -> None:
    _rename("error", "combined")


def downgrade() -> None:
    _rename("combined", "error")
