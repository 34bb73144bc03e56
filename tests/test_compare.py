"""`lightcuts compare`: the error-against-time report and its cached reference."""
import csv
import json
import pathlib

import lightcuts.tools.cli as cli
import lightcuts.tools.compare as compare

SCENE = str(pathlib.Path(__file__).parents[1] / "scenes" / "point_spot_directional.xml")


def test_compare_writes_the_report_and_reuses_the_reference(tmp_path, capsys):
    args = ["compare", SCENE, "--out", str(tmp_path), "-D", "res=8", "--ref-spp", "64",
            "--repeats", "1", "--lights", "64"]
    assert cli.main(args) == 0
    rows = list(csv.DictReader(open(tmp_path / "results.csv")))
    kinds = {r["integrator"] for r in rows}
    assert kinds == {"path", "linear", "ward", "lightcuts", "stochastic_lightcuts",
                     "light_tree_path"}
    for kind in ("path", "light_tree_path"):
        assert len([r for r in rows if r["integrator"] == kind]) == len(compare.PATH_SPP)
    assert len([r for r in rows if r["integrator"] == "stochastic_lightcuts"]) == \
        len(compare.SLC_SPP)
    assert all(float(r["rel_mse"]) >= 0 and float(r["flip"]) >= 0 for r in rows)
    assert (tmp_path / "error_vs_time.png").exists()
    meta_path = next(tmp_path.glob("reference_*.json"))
    meta = json.loads(meta_path.read_text())
    assert meta["spp"] == 64 and meta["max_depth"] == 2 and "mitsuba" in meta
    # Second run: the cached reference is reused, not re-rendered (one integrator is enough
    # to read it).
    exr = next(tmp_path.glob("reference_*.exr"))
    stamp = exr.stat().st_mtime_ns
    assert cli.main(args + ["--integrator", "linear"]) == 0
    assert exr.stat().st_mtime_ns == stamp
    assert "reference: path max_depth=2, 64 spp" in capsys.readouterr().out


def test_metrics_against_known_images():
    import numpy as np

    ref = np.full((8, 8, 3), 0.5, np.float32)
    assert compare.rel_mse(ref, ref) == 0 and compare.mean_rel_error(ref, ref) == 0
    off = ref * 1.1
    assert abs(compare.mean_rel_error(off, ref) - 0.1) < 1e-5
    assert compare.flip_error(off, ref) > compare.flip_error(ref, ref)


def test_emission_rows_only_where_the_camera_sees_emitters():
    import lightcuts

    scenes = pathlib.Path(SCENE).parent
    assert not compare.sees_emitters(lightcuts.load_file(SCENE, res=8))  # point lights only
    assert compare.sees_emitters(lightcuts.load_file(str(scenes / "stress" / "many_lamps.xml"),
                                                     res=8))

    def emission_rows(**kw):
        return [(p, i["emission_spp"], s) for k, p, i, s in
                compare.configurations(0, 64, 5, 2, integrators=("lightcuts",), **kw)
                if "emission_spp" in i]

    assert emission_rows() == [(f"threshold=0.02 emission_spp={e}", e, (s,))
                               for s, e in compare.LC_EMISSION]
    assert emission_rows(lc_emission=()) == []
    # The user's emission_spp is every lightcuts row's; no rows of compare's own then.
    rows = emission_rows(params={"emission_spp": 8})
    assert rows and all(e == 8 and "emission_spp=" not in p for p, e, _ in rows)
