"""Text readers: Motive CSV (real files), Vicon CSV, Qualisys 6D TSV, generic CSV."""
import os

import numpy as np
import pytest

from rbm_addon.errors import RbmError, RbmInputError
from rbm_addon.readers import read_markers, read_tracks
from rbm_addon.readers.clusters import kabsch
from rbm_addon.rotations import (axis_angle_to_quat, euler_to_matrix, geodesic_angle, quat_conjugate,
                                 quat_multiply, quat_to_axis_angle, quat_to_matrix, matrix_to_axis_angle)
from rbm_addon.tracks import up_axis_matrix

MOTIVE = "csv/optitrack_motive/"


def test_motive_121_rigid_body(shared_data):
    tr = read_tracks(os.path.join(shared_data, MOTIVE, "cmuphyscomp_sample_optitrack_take.csv"))
    assert tr.names == ["Rigid Body 1"] and tr.fps == 120 and tr.num_frames == 250 and tr.valid.all()
    assert tr.metadata["up_axis_source"].startswith("Y") and tr.metadata["units"] == "meters"
    # first data line: qx,qy,qz,qw = 0.000035,0.000016,-0.000030,-1.0; position 0.060002,0.019150,0.076611
    np.testing.assert_allclose(tr.positions[0, 0], [0.060002, 0.019150, 0.076611])
    assert geodesic_angle(tr.quaternions[0, 0], [1, 0, 0, 0]) < 1e-3
    np.testing.assert_allclose(tr.residuals[0, 0], 0.000004)


def test_motive_quaternion_order_agrees_with_the_markers_motion(shared_data):
    """The body's small rotations (0.025 deg) must follow the labelled markers' own rigid motion:
    the rotation vectors of q_t q_0^-1 correlate with those of a Kabsch fit of the 3 markers."""
    path = os.path.join(shared_data, MOTIVE, "cmuphyscomp_sample_optitrack_take.csv")
    tr = read_tracks(path)
    mk = read_markers(path)
    x = mk.positions[:, [mk.labels.index(f"Rigid Body 1:Marker{k}") for k in (1, 2, 3)]]
    r, _, _, _ = kabsch(x[0], x, np.ones(x.shape[:2]))
    rk = matrix_to_axis_angle(r)

    def corr(q):
        rv = quat_to_axis_angle(quat_multiply(q, quat_conjugate(q[:1])))
        a, b = rv - rv.mean(0), rk - rk.mean(0)
        return np.sum(a * b) / np.sqrt(np.sum(a * a) * np.sum(b * b))

    q = tr.quaternions[:, 0]
    wxyz_misread = q[:, [1, 2, 3, 0]]                         # the file's x,y,z,w taken as w,x,y,z
    assert corr(q) > 0.9
    assert corr(q) > corr(wxyz_misread / np.linalg.norm(wxyz_misread, axis=1, keepdims=True)) + 0.1
    assert corr(quat_conjugate(q)) < -0.9                     # the inverse rotation runs backwards


def test_motive_123_markers_in_millimetres(shared_data):
    path = os.path.join(shared_data, MOTIVE, "ha5dzs_test_markers_enabled.csv.gz")
    mk = read_markers(path)
    assert len(mk.labels) == 18 and mk.fps == 360 and mk.num_frames == 1353
    np.testing.assert_allclose(mk.positions[0, 0], [2.659741943, -0.830793884, -2.862191650])
    with pytest.raises(RbmInputError, match="no rigid bodies and no marker clusters"):
        read_tracks(path)                                      # only unlabeled markers
    with pytest.raises(RbmInputError, match="ha5dzs_test_default.csv"):
        read_tracks(os.path.join(shared_data, MOTIVE, "ha5dzs_test_default.csv"))


def vicon_text(rotation_cells, tx=(100.0, 200.0, 300.0)):
    rows = ["Objects", "100", ",,wand,,,,,", "Frame,Sub Frame,RX,RY,RZ,TX,TY,TZ",
            ",,deg,deg,deg,mm,mm,mm"]
    rows.append("1,0," + ",".join(map(str, rotation_cells)) + "," + ",".join(map(str, tx)))
    rows.append("2,0,,,,,,")
    rows += ["", "Trajectories", "100"]
    return ("\n".join(rows) + "\n").encode()


def test_vicon_helical_and_euler(tmp_path):
    p = tmp_path / "v.csv"
    p.write_bytes(vicon_text([0, 0, 90]))
    tr = read_tracks(p)
    assert tr.names == ["wand"] and tr.fps == 100 and list(tr.valid[:, 0]) == [True, False]
    c = up_axis_matrix("Z")
    np.testing.assert_allclose(tr.positions[0, 0], c @ [0.1, 0.2, 0.3])
    want = c @ quat_to_matrix(axis_angle_to_quat(np.deg2rad([0, 0, 90.0])))
    np.testing.assert_allclose(quat_to_matrix(tr.quaternions[0, 0]), want, atol=1e-12)
    p.write_bytes(vicon_text([30, 20, 10]))
    tr = read_tracks(p, rotation="XYZ")
    want = c @ euler_to_matrix(np.deg2rad([30.0, 20, 10]), "XYZ")
    np.testing.assert_allclose(quat_to_matrix(tr.quaternions[0, 0]), want, atol=1e-12)
    tr = read_tracks(p, up_axis="Y")
    np.testing.assert_allclose(tr.positions[0, 0], [0.1, 0.2, 0.3])


def qualisys_text(rot, rpy, names=("rb1",)):
    head = ["NO_OF_FRAMES\t2", "NO_OF_CAMERAS\t8", f"NO_OF_BODIES\t{len(names)}", "FREQUENCY\t100",
            "NO_OF_ANALOG\t0", "ANALOG_FREQUENCY\t0", "DESCRIPTION\t--", "TIME_STAMP\t2020-01-01, 10:00:00\t0.0",
            "DATA_INCLUDED\t6D", "BODY_NAMES\t" + "\t".join(names)]
    block = "X\tY\tZ\tRoll\tPitch\tYaw\tResidual\t" + "\t".join(f"Rot[{i}]" for i in range(9))
    cols = "Frame\tTime\t" + "\t".join([block] * len(names)) + "\t"
    row1 = "1\t0.000\t" + "\t".join(["100\t200\t300\t" + "\t".join(map(str, rpy)) + "\t0.5\t" +
                                     "\t".join(map(str, rot))] * len(names)) + "\t"
    row2 = "2\t0.010\t" + "\t".join(["NaN"] * 16 * len(names)) + "\t"
    return "\r\n".join(head + [cols, row1, row2]).encode() + b"\r\n"


def test_qualisys_6d_tsv(tmp_path):
    rpy = np.array([30.0, -20.0, 50.0])
    r = euler_to_matrix(np.deg2rad(rpy), "XYZ")
    p = tmp_path / "q.tsv"
    p.write_bytes(qualisys_text(r.T.ravel(), rpy, ("a", "b")))      # column-major Rot[0..8]
    tr = read_tracks(p)
    assert tr.names == ["a", "b"] and tr.fps == 100 and list(tr.valid[:, 0]) == [True, False]
    c = up_axis_matrix("Z")
    np.testing.assert_allclose(quat_to_matrix(tr.quaternions[0, 0]), c @ r, atol=1e-12)
    np.testing.assert_allclose(tr.positions[0, 0], c @ [0.1, 0.2, 0.3])
    np.testing.assert_allclose(tr.residuals[0, 0], 0.0005)
    assert tr.metadata["rotation_matrix"] == "column-major"
    p.write_bytes(qualisys_text(r.ravel(), rpy))                    # row-major: detected from RPY
    tr = read_tracks(p)
    np.testing.assert_allclose(quat_to_matrix(tr.quaternions[0, 0]), c @ r, atol=1e-12)


def test_generic_csv_errors_name_file_and_line(tmp_path):
    p = tmp_path / "g.csv"
    p.write_text("# fps=100\nframe,time,name,x,y,z,qw,qx,qy,qz\n0,0,a,1,2,3,1,0,0,0\nx,0,a,1,2,3,1,0,0,0\n")
    with pytest.raises(RbmError, match=r"g.csv: line 4"):
        read_tracks(p)
    p.write_text("frame,time,name,x,y,z,qw,qx,qy,qz\n0,0,a,1,2,3,1,0,0,0\n0,0,a,1,2,3,1,0,0,0\n")
    with pytest.raises(RbmError, match="twice"):
        read_tracks(p)
    p.write_text("# units=mm\n# up_axis=Z\nframe,time,name,x,y,z,qw,qx,qy,qz\n"
                 "0,0,a,1,2,3,2,0,0,0\n1,0.01,a,,2,3,1,0,0,0\n2,0.02,a,1,2,3,1,0,0,0\n")
    tr = read_tracks(p)
    assert tr.fps == pytest.approx(100) and list(tr.valid[:, 0]) == [True, False, True]
    np.testing.assert_allclose(tr.positions[0, 0], [0.001, 0.003, -0.002])
    np.testing.assert_allclose(np.linalg.norm(tr.quaternions, axis=-1), 1)


def test_motive_euler_rotation_type_and_millimetres(tmp_path):
    head = ("Format Version,1.23,Take Name,t,Capture Frame Rate,100.000000,Export Frame Rate,100.000000,"
            "Rotation Type,XYZ,Length Units,Millimeters,Coordinate Space,Global\n\n")
    rows = [",Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body",
            ",Name,plate,plate,plate,plate,plate,plate",
            ",ID,1,1,1,1,1,1",
            ",,Rotation,Rotation,Rotation,Position,Position,Position",
            "Frame,Time (Seconds),X,Y,Z,X,Y,Z",
            "0,0.000000,10.0,20.0,30.0,100.0,200.0,300.0",
            "1,0.010000,,,,,,"]
    p = tmp_path / "euler.csv"
    p.write_text(head + "\n".join(rows) + "\n")
    tr = read_tracks(p)
    assert tr.names == ["plate"] and tr.fps == 100 and list(tr.valid[:, 0]) == [True, False]
    np.testing.assert_allclose(tr.positions[0, 0], [0.1, 0.2, 0.3])               # mm -> m, Y up kept
    want = euler_to_matrix(np.deg2rad([10.0, 20.0, 30.0]), "XYZ")
    np.testing.assert_allclose(quat_to_matrix(tr.quaternions[0, 0]), want, atol=1e-12)
