"""Stage progress: what a stage has done so far, committed within it (the folds done).

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-12
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = '0002'
down_revision = '0001'
branch_labels = None
depends_on = None


def upgrade() -> None:
    # Nullable: rows written before this revision have none, which reads as no progress.
    with op.batch_alter_table('stage_records') as batch:
        batch.add_column(sa.Column('progress', sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table('stage_records') as batch:
        batch.drop_column('progress')
