"""The streaming solve equals the whole-take solve: a 120 Hz C3D take longer than one block, with
plate gaps short (filled) and long (left) across block seams, solved block by block by the command
line and by StreamSolve at several block sizes, against the in-memory chain (read whole, fill gaps,
calibrate, apply, solver.solve, resample the motion) to 1e-6."""
import os

import numpy as np
import pytest

from rbm_addon import cli, solver
from rbm_addon.blend import WindowBlend, blend_weights
from rbm_addon.body import load_body
from rbm_addon.calibration import calibrate
from rbm_addon.errors import RbmInputError
from rbm_addon.layout import preset
from rbm_addon.readers import read_tracks
from rbm_addon.refine import RefineWeights, refine
from rbm_addon.readers.blocks import C3dBlocks, TracksSource, open_take
from rbm_addon.rotations import axis_angle_to_matrix, axis_angle_to_quat, quat_to_axis_angle
from rbm_addon.stream import StreamSolve, resampled_blocks
from rbm_addon.tracks import RigidBodyTracks, SmplMotion, fill_gaps, resample
from tools.long_take import write_long_take

LAYOUT = preset("rbm-all")
FRAMES = 8200          # 120 Hz: 4100 model frames at 60 Hz, more than one block of 64 x 60
GAPS = [("l_hand", 7675, 10), ("r_shin", 7690, 40), ("head", 200, 12), ("chest", 3000, 13),
        ("l_foot", 8190, 10)]


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    path = tmp_path_factory.mktemp("stream") / "long.c3d"
    write_long_take(path, FRAMES, 120.0, GAPS)
    return str(path)


@pytest.fixture(scope="module")
def reference(take):
    """The whole-take chain, as the command line ran it before streaming."""
    tracks = fill_gaps(read_tracks(take, clusters="layout", layout=LAYOUT))
    cal = calibrate(tracks, LAYOUT, load_body("open"), 0)
    motion = solver.solve(cal.apply(tracks), threads=1, refine=False)
    return tracks, cal, motion


def same_motion(poses, trans, betas, ref):
    np.testing.assert_allclose(axis_angle_to_matrix(poses.reshape(-1, 24, 3)),
                               axis_angle_to_matrix(ref.poses.reshape(-1, 24, 3)), atol=1e-6)
    np.testing.assert_allclose(trans, ref.trans, atol=1e-6)
    np.testing.assert_allclose(betas, ref.betas, atol=1e-6)


def test_take_is_streamed_and_gaps_are_where_they_should_be(take, reference):
    src = open_take(take, LAYOUT)
    assert isinstance(src, C3dBlocks) and src.num_frames == FRAMES and src.fps == 120
    tracks = reference[0]
    col = tracks.names.index
    assert tracks.valid[7675:7685, col("l_hand")].all()            # 10 frames <= 0.1 s: filled
    assert not tracks.valid[7690:7730, col("r_shin")].any()         # 40 frames: left
    assert not tracks.valid[3000:3013, col("chest")].any()          # 13 frames > 12: left
    assert not tracks.valid[8190:, col("l_foot")].any()             # at the end: left
    src.close()


@pytest.mark.parametrize("windows_per_block", [1, 3, 64])
def test_stream_solve_equals_the_whole_take_solve(take, reference, windows_per_block):
    _, cal, ref = reference
    src = open_take(take, LAYOUT)
    run = StreamSolve(src, prepare=cal.apply, threads=1, windows_per_block=windows_per_block)
    blocks = list(run.motion_blocks())
    assert len(blocks) > 1 and run.frames == ref.num_frames
    assert [b.metadata["first_frame"] for b in blocks] == list(np.cumsum([0] + [b.num_frames for b in blocks])[:-1])
    same_motion(np.concatenate([b.poses for b in blocks]), np.concatenate([b.trans for b in blocks]),
                run.betas, ref)
    src.close()


def test_command_line_streams_to_the_same_npz(take, reference, tmp_path, capsys):
    _, cal, ref = reference
    out = tmp_path / "m.npz"
    assert cli.main(["solve", take, "--calibration-frame", "0", "--threads", "1", "--fps", "50", "--no-refine",
                     "-o", str(out)]) == 0
    assert "streamed in blocks" in capsys.readouterr().err
    joints = RigidBodyTracks([f"j{k}" for k in range(24)], ref.fps, np.repeat(ref.trans[:, None], 24, 1),
                             axis_angle_to_quat(ref.poses), np.ones((ref.num_frames, 24), bool))
    slow = resample(joints, 50.0)                                   # independent whole-motion resample
    want = type(ref)(betas=ref.betas, poses=quat_to_axis_angle(slow.quaternions), trans=slow.positions[:, 0],
                     fps=50.0)
    with np.load(out) as z:
        assert float(z["mocap_framerate"]) == 50.0 and z["poses"].shape == (want.num_frames, 72)
        same_motion(z["poses"], z["trans"], z["betas"], want)
    assert os.listdir(tmp_path) == ["m.npz"]


def test_resampled_blocks_match_a_whole_resample_for_any_block_split():
    rng = np.random.default_rng(1)
    n = 301
    poses = rng.normal(scale=0.5, size=(n, 24, 3))
    trans = np.cumsum(rng.normal(size=(n, 3)), axis=0)
    for split in ([301], [1, 300], [7, 1, 93, 200], [150, 151]):
        cuts = np.cumsum([0] + split)
        blocks = [SmplMotion(np.zeros(10), poses[a:b], trans[a:b], 60.0) for a, b in zip(cuts[:-1], cuts[1:])]
        for fps in (50.0, 24.0, 119.0):
            out = list(resampled_blocks(iter(blocks), n, 60.0, fps))
            got = np.concatenate([b.trans for b in out])
            joints = RigidBodyTracks([f"j{k}" for k in range(24)], 60.0, np.repeat(trans[:, None], 24, 1),
                                     axis_angle_to_quat(poses), np.ones((n, 24), bool))
            whole = resample(joints, fps)
            np.testing.assert_allclose(got, whole.positions[:, 0], atol=1e-12)
            np.testing.assert_allclose(axis_angle_to_matrix(np.concatenate([b.poses for b in out])),
                                       axis_angle_to_matrix(quat_to_axis_angle(whole.quaternions)), atol=1e-9)


def test_window_blend_in_batches_equals_one_batch_and_ramps_are_complementary():
    rng = np.random.default_rng(2)
    frames, window, stride = 437, 120, 60
    starts = WindowBlend(frames, window, stride).starts
    out = {"pose": rng.normal(size=(len(starts), window, 24, 3)), "trans": rng.normal(size=(len(starts), window, 3)),
           "betas": rng.normal(size=(len(starts), window, 10))}
    one = WindowBlend(frames, window, stride).add(out)
    parts, blend = [], WindowBlend(frames, window, stride)
    for a, b in ((0, 1), (1, 4), (4, len(starts))):
        parts.append(blend.add({k: v[a:b] for k, v in out.items()}))
    assert [p[0] for p in parts] == [0, int(starts[1]), int(starts[4])]
    np.testing.assert_array_equal(np.concatenate([p[2] for p in parts]), one[2])
    np.testing.assert_array_equal(np.concatenate([p[1] for p in parts]), one[1])
    w = blend_weights(starts, window, frames)
    total, cover = np.zeros(frames), np.zeros(frames, int)
    for k, s in enumerate(starts):
        total[s:s + window] += w[k]
        cover[s:s + window] += 1
    np.testing.assert_allclose(total[cover <= 2], 1.0)                # complementary ramps
    assert (total > 0).all() and (cover == 3).any()                   # the flush last window: 3


def test_a_file_changing_while_streamed_is_an_error(take, tmp_path):
    path = tmp_path / "growing.c3d"
    path.write_bytes(open(take, "rb").read())
    src = open_take(str(path), LAYOUT)
    src.read(0, 100)
    with open(path, "ab") as fh:
        fh.write(b"\0" * 1024)
    with pytest.raises(RbmInputError, match="changed while it was being read"):
        src.read(100, 200)
    src.close()


def test_other_files_are_read_whole_and_served_in_blocks(tmp_path):
    from tests.core.test_readers_csv import qualisys_text

    p = tmp_path / "q.tsv"
    p.write_bytes(qualisys_text(np.eye(3).ravel(), [0.0, 0.0, 0.0]))
    src = open_take(str(p), LAYOUT)
    assert isinstance(src, TracksSource) and not src.streamed and src.read(1, 2).num_frames == 1


def test_stream_equals_whole_take_when_resampling_blends_two_frames(tmp_path):
    """A 100 Hz take: every model frame blends two source frames (t > 0), gaps across the seams."""
    path = tmp_path / "take100.c3d"
    write_long_take(path, 2600, 100.0, [("l_hand", 600, 9), ("r_foot", 1199, 30), ("head", 1300, 10)])
    tracks = fill_gaps(read_tracks(path, clusters="layout", layout=LAYOUT))
    cal = calibrate(tracks, LAYOUT, load_body("open"), 0)
    ref = solver.solve(cal.apply(tracks), threads=1, refine=False)
    src = open_take(str(path), LAYOUT)
    run = StreamSolve(src, prepare=cal.apply, threads=1, windows_per_block=2)
    blocks = list(run.motion_blocks())
    assert len(blocks) > 3 and run.resampled
    same_motion(np.concatenate([b.poses for b in blocks]), np.concatenate([b.trans for b in blocks]),
                run.betas, ref)
    src.close()


def write_motive_bodies(path, tracks, reps):
    """``tracks`` repeated ``reps`` times as a Motive 1.23 CSV of rigid bodies (Y up, metres)."""
    n = len(tracks.names)
    head = (f"Format Version,1.23,Take Name,t,Capture Frame Rate,{tracks.fps:f},Export Frame Rate,"
            f"{tracks.fps:f},Rotation Type,Quaternion,Length Units,Meters,Coordinate Space,Global\n\n")
    rows = [",Type" + ",Rigid Body" * 7 * n, ",Name" + "".join(f",{b}" * 7 for b in tracks.names),
            ",ID" + "".join(f",{k + 1}" * 7 for k in range(n)),
            ",," + ",".join((["Rotation"] * 4 + ["Position"] * 3) * n),
            "Frame,Time (Seconds)," + ",".join(list("XYZWXYZ") * n)]
    q, p, v = tracks.quaternions, tracks.positions, tracks.valid
    with open(path, "w") as fh:
        fh.write(head + "\n".join(rows) + "\n")
        for r in range(reps):
            for t in range(tracks.num_frames):
                f = r * tracks.num_frames + t
                cells = []
                for k in range(n):
                    cells += [f"{x:.6f}" for x in (*q[t, k, 1:], q[t, k, 0], *p[t, k])] if v[t, k] else [""] * 7
                fh.write(f"{f},{f / tracks.fps:.6f}," + ",".join(cells) + "\n")


def test_motive_csv_is_streamed_by_rows_and_equals_the_whole_take(tmp_path, capsys):
    from rbm_addon.readers.blocks import MotiveBlocks

    base = read_tracks(os.path.join(os.path.dirname(__file__), "..", "..", "examples", "sample_take.c3d"),
                       clusters="layout", layout=LAYOUT)
    path = tmp_path / "bodies.csv"
    reps = max(2, 5000 // base.num_frames)                            # ~5000 rows at 60 Hz
    write_motive_bodies(path, base, reps)
    src = open_take(str(path), LAYOUT)
    assert isinstance(src, MotiveBlocks) and src.num_frames == reps * base.num_frames > MotiveBlocks.ROWS
    tracks = fill_gaps(read_tracks(path, layout=LAYOUT))
    cal = calibrate(tracks, LAYOUT, load_body("open"), 0)
    ref = solver.solve(cal.apply(tracks), threads=1, refine=False)
    run = StreamSolve(src, prepare=cal.apply, threads=1, windows_per_block=5)
    blocks = list(run.motion_blocks())
    assert len(blocks) > 3
    same_motion(np.concatenate([b.poses for b in blocks]), np.concatenate([b.trans for b in blocks]),
                run.betas, ref)
    src.close()
    out = tmp_path / "m.npz"
    assert cli.main(["solve", str(path), "--calibration-frame", "0", "-o", str(out)]) == 0
    assert "streamed in blocks" in capsys.readouterr().err


def _angles_deg(a, b):
    r = np.swapaxes(axis_angle_to_matrix(a.reshape(-1, 24, 3)), -1, -2) @ axis_angle_to_matrix(b.reshape(-1, 24, 3))
    return np.degrees(np.arccos(np.clip((np.trace(r, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))


def test_refinement_by_blocks_stays_close_to_the_whole_take_refinement(tmp_path):
    """RefineStep on 5 blocks (context frames held fixed, β from the first block) against
    refine on the whole take: with the stream's β the same fit but near the seams; with the
    whole take's own β (from the whole take, not its first 3 s) a skeleton within 1 cm and far
    closer than the network is."""
    from rbm_addon.refine_blocks import RefineStep

    path = tmp_path / "take100.c3d"
    write_long_take(path, 2600, 100.0, [("l_hand", 600, 9)])
    tracks = fill_gaps(read_tracks(path, clusters="layout", layout=LAYOUT))
    cal = calibrate(tracks, LAYOUT, load_body("open"), (28, 88))
    whole = solver.solve(cal.apply(tracks), threads=1)
    net = solver.solve(cal.apply(tracks), threads=1, refine=False)
    src = open_take(str(path), LAYOUT)
    step = RefineStep(LAYOUT)
    blocks = list(StreamSolve(src, prepare=cal.apply, threads=1, steps=[step], windows_per_block=5).motion_blocks())
    src.close()
    assert len(blocks) == 5 and all("refine" in b.metadata for b in blocks)
    poses = np.concatenate([b.poses for b in blocks])
    assert sum(len(b.metadata["refine"]["residual_mm"]) for b in blocks) == whole.num_frames
    d, d_net = _angles_deg(poses, whole.poses), _angles_deg(net.poses, whole.poses)
    assert np.median(d) < 0.25 * np.median(d_net)
    skeletons = [load_body("open").rest_joints(b)[0] for b in (step.betas, whole.betas)]
    assert np.linalg.norm(skeletons[0] - skeletons[1], axis=-1).max() < 0.01   # joints within 1 cm
    same_beta = refine(SmplMotion(step.betas, net.poses, net.trans, net.fps),
                       resample(cal.apply(tracks), net.fps), load_body("open"), LAYOUT,
                       weights=RefineWeights(betas=0.0, beta_iterations=0))
    d = _angles_deg(poses, same_beta.poses)
    assert np.median(d) < 0.1 and np.percentile(d, 99) < 5.0
    np.testing.assert_allclose(np.concatenate([b.trans for b in blocks]), whole.trans, atol=0.005)
