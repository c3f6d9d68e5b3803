"""Every real file under shared/data/c3d and shared/data/csv imports or fails with an RbmError
that names the file; the outcomes of the files the project relies on are pinned."""
import os

import pytest

from rbm_addon.errors import RbmError
from rbm_addon.readers import read_tracks

IMPORTS = {  # file -> rigid bodies expected among the names
    "c3d/kineticstoolkit/C3DRotationExample.c3d": ["pelvis", "head", "l_hand"],
    "c3d/kineticstoolkit/kinematics_basket_sprint.c3d": ["ArmL", "ForearmL", "WheelchairL", "SWL"],
    "c3d/kineticstoolkit/kinematics_racing_static.c3d": ["ScapulaL", "ArmR", "ForearmR"],
    "c3d/btkdata/others/FunctionalWalk.c3d": ["LF", "RF", "LT", "RT"],
    "c3d/ezc3d-testFiles/Vicon.c3d": ["boite"],
    "c3d/kineticstoolkit/FP_Type3.c3d": ["RT", "LT", "RS", "LS"],
    "csv/optitrack_motive/cmuphyscomp_sample_optitrack_take.csv": ["Rigid Body 1"],
}


def all_files(root):
    out = []
    for group in ("c3d", "csv"):
        for d, _, files in os.walk(os.path.join(root, group)):
            out += [os.path.join(d, f) for f in files if not f.lower().endswith(".txt")]
    return sorted(out)


@pytest.fixture(scope="session")
def outcomes(shared_data):
    """Read every file once per session: path -> RigidBodyTracks or RbmError."""
    res = {}
    for path in all_files(shared_data):
        try:
            res[path] = read_tracks(path)
        except RbmError as e:
            res[path] = e
    return res


def test_every_file_imports_or_raises_rbm_error_naming_it(outcomes):
    assert len(outcomes) >= 44
    for path, out in outcomes.items():
        if isinstance(out, RbmError):
            assert path in str(out) and len(str(out)) > len(path) + 20, str(out)
        else:
            assert out.num_frames > 0 and out.valid.any(), path
            assert out.metadata["source"] == path and out.metadata["up_axis"] == "Y"
            for key in ("system", "units", "up_axis_source", "frame_range"):
                assert key in out.metadata, (path, key)


def test_pinned_files_import(outcomes, shared_data):
    for rel, names in IMPORTS.items():
        out = outcomes[os.path.join(shared_data, rel)]
        assert not isinstance(out, RbmError), f"{rel}: {out}"
        assert set(names) <= set(out.names), (rel, out.names)
    n_ok = sum(not isinstance(o, RbmError) for o in outcomes.values())
    assert n_ok >= 24
