"""Specification of the evidence reports (``scan/verify --report``, ``report verify``).

The browser tests drive a real headless Chromium through Playwright (PyPI): Debian's ``chromium``
package at ``/usr/bin/chromium`` (``MESHMARK_CHROMIUM`` overrides), since ``playwright install``
downloads a browser build. They skip with the reason when either is missing, and fail instead
under ``MESHMARK_REQUIRE_SERVICES=1`` (CI). ``MESHMARK_README_SCREENSHOT=PATH`` makes the page
test also save its screenshot there (how README's picture is made).
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from meshmark.core.mesh import Mesh
from meshmark.db import crypto
from meshmark.pipeline.config import load_settings
from meshmark.pipeline.connect import open_repository
from meshmark.pipeline.embed import embed_file, load_asset_key
from meshmark.pipeline.report import ReportError, signing, verify_report, write_report
from meshmark.pipeline.report.render import View, rasterise, render
from meshmark.pipeline.scan import scan_file_in_context, verify_file_in_context
from meshmark.plugins.formats import read_mesh, write_ply_mesh
from meshmark.testing import attacks
from meshmark.testing.shapes import blob

OWNERS = (("alice", "Alice Archer"), ("bob", "Bob Builder"), ("carol", "Carol Carver"))
CHROMIUM = Path(os.environ.get("MESHMARK_CHROMIUM", "/usr/bin/chromium"))


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory, blob_mesh: Mesh):
    """One registry (its own home), one asset issued to three owners, bob's copy leaked through
    the demo's attack, an unrelated model; the leak's and the unrelated model's reports."""
    root = tmp_path_factory.mktemp("report")
    settings = load_settings(home=root / "home", environ={})
    repo = open_repository(settings, create=True)
    for owner_id, name in OWNERS:
        repo.add_owner(owner_id, name=name)
    model = root / "models" / "sculpture.ply"
    write_ply_mesh(model, blob_mesh.vertices, blob_mesh.faces)
    issued = {r.owner_id: r for r in embed_file(model, [o for o, _ in OWNERS], root / "out",
                                                 settings=settings, repo=repo)}  # fmt: skip
    document = read_mesh(issued["bob"].output)
    leaked = attacks.simplify(
        attacks.add_noise(Mesh.from_arrays(document.positions, document.faces), 0.003), 0.3
    )
    leak = root / "leaked" / "found-online.ply"
    write_ply_mesh(leak, leaked.vertices, leaked.faces)
    unrelated = root / "leaked" / "unrelated.ply"
    other = blob(seed=11)
    write_ply_mesh(unrelated, other.vertices, other.faces)

    (root / "reports").mkdir()
    result, context = scan_file_in_context(leak, settings=settings, repo=repo)
    match = write_report(result, context, root / "reports" / "leak.html", mode="scan",
                         settings=settings, repo=repo)  # fmt: skip
    none_result, none_context = scan_file_in_context(unrelated, settings=settings, repo=repo)
    no_match = write_report(none_result, none_context, root / "reports" / "unrelated.html",
                            mode="scan", settings=settings, repo=repo)  # fmt: skip
    yield {
        "root": root, "settings": settings, "repo": repo, "issued": issued, "leak": leak,
        "unrelated": unrelated, "result": result, "match": match,
        "none_result": none_result, "no_match": no_match,
    }  # fmt: skip
    repo.close()


def cli(world, *args: object) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MESHMARK_")}
    env["MESHMARK_HOME"] = str(world["settings"].home)
    return subprocess.run([sys.executable, "-m", "meshmark.pipeline.cli", *map(str, args)],
                          env=env, capture_output=True, text=True, timeout=180)  # fmt: skip


def verdict_sentence(html: str) -> str:
    found = re.search(r'<p class="verdict [a-z_]+" id="verdict">(.*?)</p>', html, re.S)
    assert found is not None
    return found.group(1)


# ------------------------------------------------------------------ content


def test_the_leaks_report_names_its_owner_and_its_figures_are_the_scans(world) -> None:
    result, html = world["result"], world["match"].path.read_text(encoding="utf-8")
    assert result.verdict == "match" and result.best.owner_id == "bob"
    sentence = verdict_sentence(html)
    assert sentence.startswith("This file carries the mark issued to customer Bob Builder (bob)")
    assert f"asset sculpture.ply ({result.best.asset_id})" in sentence
    assert "Alice Archer" not in html and "Carol Carver" not in html  # others by score only
    assert f"{result.best.score.bits_agree} / {result.best.score.bits_total}" in html
    assert result.file_sha256 in html
    assert world["issued"]["bob"].output_sha256 in html
    assert world["issued"]["bob"].source_sha256 in html
    assert "Kuo" in html and "meshmark report verify leak.html" in html
    assert html.count("data:image/png;base64,") == 5  # suspect, issued copy, cells, null, scores
    assert not re.search(r"(src|href)=\"(https?:)?//", html)  # nothing to fetch


def test_a_report_read_through_the_taubin_trend_reproduces_the_scan(world) -> None:
    """A copy smoothed by 150 Taubin steps is named by the Taubin-trend reading: the report's
    re-read is the scan's (the null plot is kept) and its count says which reading won."""
    root, settings, repo = world["root"], world["settings"], world["repo"]
    document = read_mesh(world["issued"]["bob"].output)
    smoothed = attacks.taubin_smooth(Mesh.from_arrays(document.positions, document.faces), 150)
    path = root / "leaked" / "smoothed.ply"
    write_ply_mesh(path, smoothed.vertices, smoothed.faces)
    result, context = scan_file_in_context(path, settings=settings, repo=repo)
    assert result.verdict == "match" and result.best.owner_id == "bob"
    report = write_report(result, context, root / "reports" / "smoothed.html", mode="scan",
                          settings=settings, repo=repo)  # fmt: skip
    html = report.path.read_text(encoding="utf-8")
    assert "differs from the scan" not in html
    if "this reading is an ordinary one" in html:  # the world's keys are drawn at random
        pytest.skip("this key's ordinary reading names the 150-step copy itself: the Taubin "
                    "reading is not the one exercised")  # fmt: skip
    assert "this reading is the Taubin one" in html


def test_the_audit_entry_records_the_reports_hash(world) -> None:
    match = world["match"]
    assert match.sha256 == hashlib.sha256(match.path.read_bytes()).hexdigest()
    entries = {s.id: s for s in world["repo"].recent_scans(50)}
    entry = entries[world["result"].audit_id]
    assert entry.result["report"] == {"path": str(match.path), "sha256": match.sha256}
    assert f'<td class="value">{world["result"].audit_id}</td>' in match.path.read_text()


def test_a_no_match_report_says_why_and_accuses_nobody(world) -> None:
    result, html = world["none_result"], world["no_match"].path.read_text(encoding="utf-8")
    assert result.verdict == "no_match"
    sentence = verdict_sentence(html)
    assert sentence.startswith("No match")
    assert "no customer is accused" in sentence
    for owner_id, name in OWNERS:
        assert name not in html
        assert not re.search(rf"\b{owner_id}\b", html), owner_id
    reasons = re.search(r'<ul class="reasons" id="reasons">(.*?)</ul>', html, re.S).group(1)
    best = result.best
    assert best is not None and f"asset {best.asset_id}" in reasons
    assert "probability" in reasons and "threshold" in reasons


def test_no_secret_appears_in_a_report(world) -> None:
    settings, repo = world["settings"], world["repo"]
    key = load_asset_key(repo, world["result"].best.asset_id)
    master = (settings.home / crypto.MASTER_KEY_FILE).read_bytes()
    private_pem = (settings.home / signing.KEY_FILE).read_text()
    seed = signing.signing_key(settings.home).seed
    for report in (world["match"].path, world["no_match"].path):
        data = report.read_bytes()
        text = data.decode("utf-8").lower()
        for secret in (key.secret, master, seed):
            assert secret not in data
            assert secret.hex() not in text
            assert base64.b64encode(secret).decode().lower() not in text
            assert base64.urlsafe_b64encode(secret).decode().rstrip("=").lower() not in text
        body = "".join(private_pem.strip().splitlines()[1:-1]).lower()
        assert body not in text


# ------------------------------------------------------------------ signature


def test_an_untouched_report_verifies_and_a_changed_figure_does_not(world, tmp_path) -> None:
    original = world["match"].path
    done = cli(world, "report", "verify", original, "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout) == {"path": str(original), "valid": True}

    data = original.read_bytes()
    bits = world["result"].best.score
    figure = f"{bits.bits_agree} / {bits.bits_total}".encode()
    assert data.count(figure) == 1
    tampered = tmp_path / "tampered.html"
    tampered.write_bytes(
        data.replace(figure, f"{bits.bits_agree - 9} / {bits.bits_total}".encode())
    )
    done = cli(world, "report", "verify", tampered, "--json")
    assert done.returncode == 1, done.stderr
    assert json.loads(done.stdout) == {"path": str(tampered), "valid": False}
    done = cli(world, "report", "verify", tampered)
    assert done.returncode == 1 and "NOT valid" in done.stdout


def test_report_verify_errors_are_exit_2(world, tmp_path) -> None:
    unsigned = tmp_path / "unsigned.html"
    unsigned.write_text("<!DOCTYPE html><p>hello</p>\n")
    for path in (unsigned, tmp_path / "missing.html"):
        done = cli(world, "report", "verify", path)
        assert done.returncode == 2
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and str(path) in lines[0], done.stderr


def test_the_exported_public_key_checks_reports_and_another_key_does_not(world, tmp_path) -> None:
    pem = tmp_path / "store.pub.pem"
    done = cli(world, "report", "public-key", "--out", pem, "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["key_id"] in world["match"].path.read_text()
    assert "PRIVATE" not in pem.read_text()
    assert verify_report(world["match"].path, public_key_file=pem).valid
    other = tmp_path / "other.pub.pem"
    other.write_text(signing.public_key_pem(tmp_path / "other-home"))
    checked = verify_report(world["match"].path, public_key_file=other)
    assert not checked.valid and "not by this key" in checked.reason
    mode = (world["settings"].home / signing.KEY_FILE).stat().st_mode & 0o777
    assert mode == 0o600


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl not installed")
def test_a_report_checks_without_meshmark_as_it_says(world, tmp_path) -> None:
    report = tmp_path / "leak.html"
    shutil.copy(world["match"].path, report)
    (tmp_path / "meshmark-report.pub.pem").write_text(
        signing.public_key_pem(world["settings"].home)
    )
    command = re.search(r"<th>Without meshmark</th><td><code>(.*?)</code>", report.read_text())
    from html import unescape

    done = subprocess.run(unescape(command.group(1)), shell=True, cwd=tmp_path,
                          capture_output=True, text=True)  # fmt: skip
    assert done.returncode == 0 and "Signature Verified Successfully" in done.stdout, done
    report.write_bytes(report.read_bytes().replace(b"Bits agreeing", b"Bits  agreeing"))
    done = subprocess.run(unescape(command.group(1)), shell=True, cwd=tmp_path,
                          capture_output=True, text=True)  # fmt: skip
    assert done.returncode != 0


# ------------------------------------------------------------------ the commands


def test_scan_json_gains_the_report_and_verify_writes_one_too(world, tmp_path) -> None:
    path = tmp_path / "scan.html"
    done = cli(world, "scan", world["leak"], "--report", path, "--json")
    assert done.returncode == 0, done.stderr
    document = json.loads(done.stdout)
    assert document["verdict"] == "match" and document["best"]["owner_id"] == "bob"
    assert document["report"] == {
        "path": str(path),
        "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
    }
    asset = document["best"]["asset_id"]
    path = tmp_path / "verify.html"
    done = cli(world, "verify", world["leak"], "--asset", asset, "--owner", "carol",
               "--report", path, "--json")  # fmt: skip
    assert done.returncode == 1, done.stderr  # carol's mark is not in bob's copy
    document = json.loads(done.stdout)
    assert document["verdict"] == "no_match" and document["report"]["path"] == str(path)
    html = path.read_text()
    assert verdict_sentence(html).startswith("No match") and "Carol Carver" not in html
    done = cli(world, "scan", world["leak"], world["unrelated"], "--report", path)
    assert done.returncode == 2 and "one FILE" in done.stderr


@pytest.mark.parametrize("where", ["missing folder", "a folder"])
def test_an_unwritable_report_is_one_error_and_the_scan_is_still_audited(
    world, tmp_path, where
) -> None:
    path = tmp_path / "no" / "such" / "r.html" if where == "missing folder" else tmp_path
    before = {s.id for s in world["repo"].recent_scans(100)}
    done = cli(world, "scan", world["leak"], "--report", path, "--json")
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"meshmark: {path}: cannot write the report")
    assert done.stdout == ""
    new = [s for s in world["repo"].recent_scans(100) if s.id not in before]
    assert len(new) == 1 and new[0].verdict == "match" and new[0].best_owner_id == "bob"
    assert new[0].result["report"]["path"] == str(path) and "error" in new[0].result["report"]


def test_write_report_raises_a_report_error_and_records_it(world, tmp_path) -> None:
    settings, repo = world["settings"], world["repo"]
    _, result, context = verify_file_in_context(
        world["leak"], world["result"].best.asset_id, "bob", settings=settings, repo=repo
    )
    path = tmp_path / "x" / "r.html"
    with pytest.raises(ReportError, match="folder does not exist"):
        write_report(result, context, path, mode="verify", settings=settings, repo=repo)
    entry = next(s for s in repo.recent_scans(100) if s.id == result.audit_id)
    assert entry.result["mode"] == "verify"
    assert entry.result["report"] == {
        "path": str(path),
        "error": "cannot write the report: its folder does not exist",
    }


# ------------------------------------------------------------------ the renderer


def test_the_rasteriser_fills_a_triangle_and_keeps_the_nearest_face() -> None:
    xy = np.array([[0.0, 0.0], [8.0, 0.0], [0.0, 8.0], [0.0, 0.0], [8.0, 0.0], [8.0, 8.0]])
    depth = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    image = rasterise(xy, depth, faces, 8, 8)
    j, i = np.mgrid[0:8, 0:8] + 0.5
    assert np.array_equal(image == 0, i + j <= 8)  # pixel centres inside the nearer triangle
    assert np.array_equal(image == 1, (i + j > 8) & (j <= i))
    assert np.array_equal(image == -1, (i + j > 8) & (j > i))
    faces_far_first = faces[::-1]
    assert np.array_equal(rasterise(xy, depth, faces_far_first, 8, 8) == 1, i + j <= 8)


def test_a_render_shows_the_model_on_a_white_ground(small_blob_mesh: Mesh) -> None:
    V, F = small_blob_mesh.vertices, small_blob_mesh.faces
    image = render(V, F, View.fitting(V), size=(120, 100))
    assert image.shape == (100, 120, 3) and image.dtype == np.uint8
    assert np.all(image[0, 0] == 255) and np.all(image[-1, -1] == 255)
    covered = np.any(image < 250, axis=2).mean()
    assert 0.25 < covered < 0.9
    flipped = render(V, F[:, ::-1], View.fitting(V), size=(120, 100))  # two-sided shading
    assert np.abs(flipped.astype(int) - image.astype(int)).max() <= 1


def test_pictures_never_mirror_the_model(world, small_blob_mesh: Mesh) -> None:
    from meshmark.core import robust
    from meshmark.pipeline.report import evidence

    def linear_part(V, X):
        A, *_ = np.linalg.lstsq(np.c_[V, np.ones(len(V))], X, rcond=None)
        return A[:3]

    for seed in range(4):  # blobs whose principal axes come out either handed
        mesh = blob(3, seed=seed)
        A = linear_part(mesh.vertices, evidence._rigid_own_pose(mesh))
        assert np.linalg.det(A) > 0 and np.allclose(A.T @ A, np.eye(3), atol=1e-9)
    key = load_asset_key(world["repo"], world["result"].best.asset_id)
    V = small_blob_mesh.vertices
    pose = robust.stored_pose(key)
    X = pose.coordinates(V) / np.linalg.norm(pose.frame, axis=1) * evidence._handedness(key)
    assert np.linalg.det(linear_part(V, X)) > 0


# ------------------------------------------------------------------ in a real browser


def browser_or_skip():
    """A Playwright Chromium launcher, or skip (fail under MESHMARK_REQUIRE_SERVICES=1)."""
    reason = None
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        reason = "playwright is not installed (pip install -e '.[test]')"
    if reason is None and not CHROMIUM.is_file():
        reason = f"no Chromium at {CHROMIUM} (apt-get install -y chromium)"
    if reason is not None:
        if os.environ.get("MESHMARK_REQUIRE_SERVICES") == "1":
            pytest.fail(f"browser tests unavailable: {reason}")
        pytest.skip(f"browser tests unavailable: {reason}")
    return sync_playwright


def pdf_pages(pdf: bytes) -> int:
    return len(re.findall(rb"/Type\s*/Page(?!s)", pdf))


@pytest.mark.parametrize("which", ["match", "no_match"])
def test_the_report_in_a_real_browser_offline(world, tmp_path, which) -> None:
    sync_playwright = browser_or_skip()
    report = world[which].path
    requests, errors = [], []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM))
        try:
            context = browser.new_context(offline=True, viewport={"width": 1100, "height": 900})
            page = context.new_page()
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("request", lambda r: requests.append(r.url))
            page.goto(report.as_uri(), wait_until="load")
            images = page.eval_on_selector_all(
                "img", "els => els.map(e => [e.complete, e.naturalWidth, e.naturalHeight])"
            )
            sentence = page.inner_text("#verdict")
            if which == "match":
                shot = Path(os.environ.get("MESHMARK_README_SCREENSHOT") or tmp_path / "r.png")
                page.screenshot(
                    path=str(shot),
                    full_page=True,
                    clip={"x": 0, "y": 0, "width": 1100, "height": 1500},
                )
            pdf = page.pdf(format="A4")
            letter = page.pdf(format="Letter")
        finally:
            browser.close()
    assert [u for u in requests if not u.startswith(("file:", "data:"))] == []
    assert errors == []
    assert len(images) == 5 if which == "match" else len(images) >= 2
    assert all(done and w > 0 and h > 0 for done, w, h in images), images
    if which == "match":
        assert "customer Bob Builder (bob)" in sentence
    else:
        assert sentence.startswith("No match") and "Bob" not in sentence
    assert 1 <= pdf_pages(pdf) <= 4 and 1 <= pdf_pages(letter) <= 4
