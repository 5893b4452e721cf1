"""Splitting an oversize flattened piece: parts are disks, the new seam is glued exactly, it follows
fold lines where there are some, and the sheets stage uses it so a large model keeps its size."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.fabrication.split import FlatPieces, boundary_loop, split_piece, to_artifact
from pipeline.geometry.core.quantities import face_areas
from tests.pipeline.geometry.test_bff import apply_cut, capped_prism, cut_cylinder
from tests.stages.test_sheets import _flat, run


def _uv_area(fp: FlatPieces, faces) -> float:
    uv3 = np.c_[fp.uv, np.zeros(len(fp.uv))]
    return float(face_areas(uv3, fp.F[faces]).sum())


@pytest.mark.parametrize("shape", ["cylinder", "prism"])
def test_split_parts_are_disks_glued_exactly(shape):
    art = _flat(*cut_cylinder()) if shape == "cylinder" else _flat(*apply_cut(*capped_prism()))
    fp = FlatPieces.from_artifact(art)
    s = split_piece(fp, 0, np.radians(5.0))
    assert s is not None and s.pieces == 2
    for p in range(s.pieces):
        faces = np.flatnonzero(s.piece == p)
        loop = boundary_loop(s.F[faces])
        assert loop is not None
        rows = s.boundary_edges[s.loop_offsets[p]:s.loop_offsets[p + 1]]
        assert np.array_equal(np.sort(rows, axis=0), np.sort(loop, axis=0))
        # Euler characteristic of a disk
        E = {tuple(sorted(e)) for f in s.F[faces].tolist() for e in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))}
        assert len(np.unique(s.F[faces])) - len(E) + len(faces) == 1
    assert _uv_area(s, np.arange(len(s.F))) == pytest.approx(_uv_area(fp, np.arange(len(fp.F))), rel=1e-12)
    pr, ok = s.partner_row, s.partner_row >= 0
    assert np.array_equal(pr[pr[ok]], np.flatnonzero(ok))          # partners are mutual
    be = s.boundary_edges
    # the two copies of every glued edge: the same 3-D edge, reversed, and equally long in the plane
    assert np.array_equal(s.V[be[ok, 0]], s.V[be[pr[ok], 1]])
    luv = np.linalg.norm(s.uv[be[:, 0]] - s.uv[be[:, 1]], axis=1)
    assert np.max(np.abs(luv[ok] - luv[pr[ok]])) <= 1e-12 * luv.max()
    new_pairs = (ok.sum() - (fp.partner_row >= 0).sum()) // 2
    assert new_pairs > 0
    if shape == "prism":  # the unrolled band is cut across its long axis mostly along former folds
        assert len(fp.fold_edges) - len(s.fold_edges) >= 0.7 * new_pairs


def test_sheets_split_a_piece_larger_than_the_sheet(tmp_path):
    art = _flat(*cut_cylinder())   # one piece: the unrolled cylinder
    res, out, js = run(art, tmp_path / "split", scale={"fit": 380}, sheet="A4")
    m = res.metrics
    assert m["pieces_split"] >= 1 and m["oversize_pieces"] == 0 and m["scale_shrink"] == 1.0
    assert m["pieces"] == 1 + m["pieces_split"]
    assert all(tuple(sz) == (210.0, 297.0) for sz in js["sheet_sizes"])   # every part on a standard A4 sheet
    ids = [lab["text"] for lab in js["labels"] if "seam" in lab]
    assert ids and all(ids.count(i) == 2 for i in ids)
    for seam in js["seams"]:   # glued lengths equal at real size
        la, lb = (np.linalg.norm(np.diff(np.array(side["points"]), axis=0), axis=1).sum() for side in seam["sides"])
        assert abs(la - lb) <= 1e-6
    # the same model with oversize: own_sheet needs a sheet larger than A4
    res2, _, js2 = run(art, tmp_path / "own", scale={"fit": 380}, sheet="A4", oversize="own_sheet")
    assert res2.metrics["oversize_pieces"] == 1 and res2.metrics["pieces_split"] == 0
    assert any(tuple(sz) != (210.0, 297.0) for sz in js2["sheet_sizes"])


def test_to_artifact_round_trips_an_unsplit_piece_set():
    art = _flat(*apply_cut(*capped_prism()))
    fp = FlatPieces.from_artifact(art)
    back = to_artifact(fp, art)
    for key in ("boundary_edges", "loop_offsets", "boundary_piece", "boundary_partner", "partner_row", "fold_edges"):
        assert np.array_equal(np.asarray(back.arrays[key]), np.asarray(art.arrays[key])), key
    assert np.array_equal(back.vertex_fields["uv"], art.vertex_fields["uv"])
    json.dumps(back.metrics)
