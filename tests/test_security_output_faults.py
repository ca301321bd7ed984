"""Issue 12, finding 10: a fault on the output side is not blamed on the input.

An output folder that cannot be written (a file where a folder should be) leaves the input in
place and the job retryable, with the reason; ``embed`` says so in one line naming the path.
"""

from __future__ import annotations

import pytest
from meshfiles import bumpy_sphere, ply_bytes

from meshmark.core.errors import MeshmarkError
from meshmark.db.models import JOB_FAILED
from meshmark.pipeline.embed import embed_file
from meshmark.pipeline.inbox import plan_inbox_file
from meshmark.pipeline.worker import enqueue, run_job


def test_an_unwritable_output_folder_is_not_the_inputs_fault(tmp_path, settings, repo):
    inbox, outbox = tmp_path / "inbox", tmp_path / "outbox"
    V, F = bumpy_sphere(4)
    source = inbox / "alice" / "sub" / "m.ply"
    source.parent.mkdir(parents=True)
    source.write_bytes(ply_bytes(V, F))
    (outbox / "alice").mkdir(parents=True)
    (outbox / "alice" / "sub").write_text("a file where the folder should be")
    job = enqueue(repo, plan_inbox_file(inbox, outbox, source))
    outcome = run_job(job.id, settings=settings, repo=repo)
    assert outcome.state == JOB_FAILED and not outcome.permanent, outcome
    assert "cannot write the output" in (outcome.error or "")
    assert source.is_file()


def test_embed_names_the_output_it_cannot_write(tmp_path, settings, repo):
    V, F = bumpy_sphere(4)
    source = tmp_path / "m.ply"
    source.write_bytes(ply_bytes(V, F))
    (tmp_path / "blocked").write_text("x")
    with pytest.raises(MeshmarkError, match="cannot write the output") as caught:
        embed_file(source, ["alice"], tmp_path / "blocked" / "m.ply", settings=settings,
                   repo=repo)
    assert "blocked" in str(caught.value)
