"""Refinement (rbm_addon.refine, docs/refine.md): the analytic Jacobian against finite
differences, noise-free recovery from a perturbed pose, a mirror-swapped plate, an occluded
plate and the gap it leaves, re-seeding, the toes, partial captures, fixed context frames, and
the temporal smoother."""
import numpy as np
import pytest

from rbm_addon.body import JOINT_NAMES, load_body
from rbm_addon.errors import RbmInputError
from rbm_addon.layout import preset
from rbm_addon.refine import (PlateProblem, RefineWeights, refine, right_jacobian_inverse, share_frames,
                              smooth)
from rbm_addon.rotations import (axis_angle_to_matrix, axis_angle_to_quat, geodesic_angle,
                                 matrix_to_axis_angle, quat_multiply, quat_to_axis_angle)
from rbm_addon.synthesis import synthesize
from rbm_addon.tracks import RigidBodyTracks, SmplMotion

LAYOUT = preset("rbm-all")
J = {n: i for i, n in enumerate(JOINT_NAMES)}
# Joints that carry a plate's segment (the plates pin them down), and joints no plate moves.
PINNED = [J[s.segment] for s in LAYOUT.sites]
HANDS, TOES = [J["left_hand"], J["right_hand"]], [J["left_foot"], J["right_foot"]]
UNPLATED = TOES + HANDS
# Pure fit: no pull towards the (perturbed) start on the pinned joints, no anatomical prior (the
# random truth is no anatomical pose), no temporal smoothing, β kept (the start has the true shape).
# Only the plates and the network prior (= the truth on the joints no plate pins down, held at
# 15°: without the anatomical prior nothing else holds the spine split and the collars).
FIT = RefineWeights(prior_deg=1e4, prior_free_deg=15.0, smooth_hz=0.0, betas=0.0, hinge=0, anatomy=0,
                    anatomy_within=0)


@pytest.fixture(scope="module")
def body():
    return load_body("open")


def _take(body, frames=30, seed=1):
    """A smooth, plausible motion (knees and elbows flexed hinges, not hyperextended) and its plates."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames)[:, None, None] / 60.0
    pose = rng.normal(size=(1, 24, 3)) * 0.15 + 0.15 * np.sin(2 * t + rng.uniform(0, 6, (1, 24, 3)))
    pose[:, [J["left_knee"], J["right_knee"]], 0] = 0.6 + 0.2 * np.sin(3 * t[:, 0])
    pose[:, J["left_elbow"], 1] = -0.8
    pose[:, J["right_elbow"], 1] = 0.7
    for knee in ("left_knee", "right_knee"):          # knees and elbows are hinges
        pose[:, J[knee], 1:] = 0.0
    for elbow in ("left_elbow", "right_elbow"):
        pose[:, J[elbow], [0, 2]] = 0.0
    trans = np.concatenate([0.2 * np.sin(t[:, 0]), 0.9 + 0 * t[:, 0], 0.5 * t[:, 0]], axis=1)
    betas = rng.normal(size=10) * 0.5
    return SmplMotion(betas, pose, trans, 60.0), synthesize(body, LAYOUT, betas, pose, trans)


def _perturbed(truth, joints, seed=2, deg=10.0, trans_m=0.03):
    rng = np.random.default_rng(seed)
    pose = truth.poses.copy()
    kick = axis_angle_to_quat(rng.normal(size=(1, len(joints), 3)) * np.radians(deg))
    pose[:, joints] = quat_to_axis_angle(quat_multiply(axis_angle_to_quat(pose[:, joints]), kick))
    return SmplMotion(truth.betas, pose, truth.trans + rng.normal(size=3) * trans_m, 60.0)


def _angles(a, b):
    return np.degrees(geodesic_angle(axis_angle_to_quat(a.poses), axis_angle_to_quat(b.poses)))


def _compose(pose, joint, axis, h):
    step = np.zeros(3)
    step[axis] = h
    out = pose.copy()
    out[:, joint] = quat_to_axis_angle(quat_multiply(axis_angle_to_quat(out[:, joint]),
                                                     axis_angle_to_quat(step)))
    return out


@pytest.mark.parametrize("scale", [0.0, 0.4])
def test_analytic_jacobian_matches_finite_differences(body, scale):
    """Every plate's rotation and position against central differences of the forward model,
    for the translation and each chain joint's right increment, at the rest pose and a bent one."""
    rng = np.random.default_rng(0)
    pose = rng.normal(size=(2, 24, 3)) * scale
    trans = rng.normal(size=(2, 3))
    betas = rng.normal(size=10)
    problem = PlateProblem(body, LAYOUT)
    state = problem.forward(betas, pose, trans)
    jac = problem.jacobians(state, body.shaped_vertices(betas, problem.binding.ring_ids)[0],
                            body.rest_joints(betas)[0])
    h, worst = 1e-6, 0.0
    for i, chain in enumerate(problem.chains):
        jpos, jrot = jac[:, i, :3], jac[:, i, 3:]
        columns = np.concatenate([np.arange(3)] + [3 + 3 * problem.active.index(j) + np.arange(3)
                                                   for j in chain])
        outside = np.setdiff1d(np.arange(problem.num_unknowns), columns)
        assert not np.any(jac[:, i][..., outside])                     # only the chain moves it
        for k, col in enumerate(columns):
            joint, axis = (None, k) if k < 3 else (chain[(k - 3) // 3], (k - 3) % 3)
            ends = []
            for sign in (1.0, -1.0):
                if joint is None:
                    tr = trans.copy()
                    tr[:, axis] += sign * h
                    st = problem.forward(betas, pose, tr)
                else:
                    st = problem.forward(betas, _compose(pose, joint, axis, sign * h), trans)
                ends.append((st["plate_rot"][:, i], st["plate_pos"][:, i]))
            (r1, p1), (r0, p0) = ends
            dphi = matrix_to_axis_angle(r1 @ np.swapaxes(r0, -1, -2)) / (2 * h)
            worst = max(worst, np.abs(dphi - jrot[..., col]).max(),
                        np.abs((p1 - p0) / (2 * h) - jpos[..., col]).max())
    assert worst < 1e-6
    # The chest rides on spine2/spine3 and the collars: its frame deforms, so it needs the
    # forward-mode path; the head rides rigidly on its chain.
    assert problem.general[LAYOUT.names.index("chest")] and not problem.general[0]


@pytest.mark.parametrize("angle", [0.0, 1e-7, 1.0, 3.0])
def test_right_jacobian_inverse_near_zero_and_pi(angle):
    rng = np.random.default_rng(3)
    axis = rng.normal(size=3)
    r = axis / np.linalg.norm(axis) * angle
    rot = axis_angle_to_matrix(r)
    h = 1e-6
    num = np.stack([(matrix_to_axis_angle(rot @ axis_angle_to_matrix(h * e))
                     - matrix_to_axis_angle(rot @ axis_angle_to_matrix(-h * e))) / (2 * h)
                    for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(right_jacobian_inverse(r), num, atol=1e-6)


def test_noise_free_plates_recover_the_pose_from_a_perturbed_start(body):
    truth, tracks = _take(body)
    start = _perturbed(truth, PINNED)
    out = refine(start, tracks, body, LAYOUT, weights=FIT, iterations=6)
    err = _angles(out, truth)
    assert err[:, PINNED].max() < 0.5
    assert np.abs(out.trans - truth.trans).max() < 1e-3
    free = [j for j in range(24) if j not in PINNED + UNPLATED]    # pelvis, spine, neck, collars
    assert err[:, free].max() < 0.5                                  # left at their prior (= truth)
    np.testing.assert_array_equal(out.poses[:, HANDS], start.poses[:, HANDS])
    np.testing.assert_array_equal(out.poses[:, TOES], 0.0)          # no plate: rested by default
    report = out.metadata["refine"]
    assert np.nanmax(report["residual_mm"]) < 0.5 and np.nanmax(report["residual_deg"]) < 0.5
    assert out.metadata["warnings"] == []


def test_a_plate_swapped_with_its_mirror_is_down_weighted_and_reported(body):
    truth, tracks = _take(body)
    swapped = tracks.positions.copy(), tracks.quaternions.copy()
    li, ri = tracks.names.index("l_hand"), tracks.names.index("r_hand")
    swapped[0][:, li], swapped[1][:, li] = tracks.positions[:, ri], tracks.quaternions[:, ri]
    bad = RigidBodyTracks(tracks.names, tracks.fps, *swapped, tracks.valid)
    start = _perturbed(truth, PINNED)
    out = refine(start, bad, body, LAYOUT, iterations=6)
    report = out.metadata["refine"]
    assert np.all(report["weight"][:, li] < 0.01) and np.all(report["weight"][:, ri] > 0.5)
    assert np.nanmin(report["residual_mm"][:, li]) > 100
    assert any("'l_hand'" in w and "mirror" in w for w in out.metadata["warnings"])
    clean = refine(start, tracks, body, LAYOUT, iterations=6)
    chain = PlateProblem(body, LAYOUT).chains[li]
    outside = [j for j in range(24) if j not in chain]
    assert _angles(out, clean)[:, outside].max() < 1.0    # the rest of the body is not dragged
    # The arm keeps its other plates; without the hand plate the priors' pull on this random,
    # non-anatomical spine and collar pose is another one (1.7° at most here).
    arm = [j for j in chain if j != J["left_wrist"]]
    assert _angles(out, clean)[:, arm].max() < 2.0
    # The wrist stays nearer its prior than the clean fit, which turns it to the truth (the
    # forearm plate, partly skinned to the wrist, and the anatomical prior still move it: 0.65 of
    # the clean turn here, 0.52 with anatomy=0).
    wrist = J["left_wrist"]
    assert _angles(out, start)[:, wrist].mean() < 0.75 * _angles(clean, start)[:, wrist].mean()


def test_a_shared_linearisation_fits_as_well_as_the_per_frame_one(body):
    """Noisy plates (2 mm, 1°), default weights, a start 10° off: sharing each run's Jacobian
    and H (the default) is as accurate as the exact per-frame Gauss-Newton step, and converges
    to the same fit (the gap after 3 iterations is the path, not the end point)."""
    truth, tracks = _take(body, frames=60)
    rng = np.random.default_rng(5)
    noisy = RigidBodyTracks(tracks.names, tracks.fps,
                            tracks.positions + rng.normal(size=tracks.positions.shape) * 0.002,
                            quat_multiply(tracks.quaternions, axis_angle_to_quat(
                                rng.normal(size=tracks.positions.shape) * np.radians(1.0))),
                            tracks.valid)
    start = _perturbed(truth, PINNED)
    assert share_frames(tracks.fps) == 4
    exact, shared = (refine(start, noisy, body, LAYOUT, share=s) for s in (1, None))
    err_exact, err_shared = (_angles(m, truth)[:, PINNED].mean() for m in (exact, shared))
    assert _angles(exact, start)[:, PINNED].mean() > 5.0             # the fit had work to do
    assert err_shared < 1.05 * err_exact
    exact, shared = (refine(start, noisy, body, LAYOUT, share=s, iterations=8) for s in (1, None))
    gap = _angles(shared, exact)[:, PINNED]
    assert gap.mean() < 0.15 and gap.max() < 1.0
    assert np.abs(shared.trans - exact.trans).max() < 1e-3


def test_polishing_refines_only_the_frames_still_moving(body):
    """Frames 0-7 start 15° off (per axis) on every plated joint, frames 8-29 at the truth
    (noise-free plates, no smoothing): after two iterations the far frames still move by more
    than ``POLISH_DEG`` and get the further iterations, the ones at the truth (step 0) do not
    and come out exactly as without polishing. With every frame far, only ``POLISH_FRACTION``
    of them are polished."""
    from rbm_addon.refine import POLISH_FRACTION, POLISH_ITERATIONS

    truth, tracks = _take(body)
    far = _perturbed(truth, PINNED, deg=15.0, trans_m=0.0)
    start = SmplMotion(truth.betas, np.concatenate([far.poses[:8], truth.poses[8:]]), truth.trans, 60.0)
    plain = refine(start, tracks, body, LAYOUT, weights=FIT, iterations=2, polish=0)
    polished = refine(start, tracks, body, LAYOUT, weights=FIT, iterations=2)
    assert plain.metadata["refine_polished"] == []
    counts = polished.metadata["refine_polished"]
    assert 1 <= len(counts) <= POLISH_ITERATIONS and 0 < counts[0] <= 8
    assert all(a >= b for a, b in zip(counts, counts[1:]))
    np.testing.assert_array_equal(polished.poses[8:], plain.poses[8:])
    err_plain, err_polished = (_angles(m, truth)[:8][:, PINNED].mean() for m in (plain, polished))
    assert err_plain > 5.0 and err_polished < 0.5 * err_plain
    everywhere = refine(far, tracks, body, LAYOUT, weights=FIT, iterations=2, polish=3)
    assert everywhere.metadata["refine_polished"][0] == int(POLISH_FRACTION * 30)


def test_the_network_toes_are_kept_by_the_share_asked_for_and_nothing_else_moves(body):
    """``network_toes`` scales each toe's rotation vector (a geodesic share of the network's
    rotation, 1 keeps it, 0 rests the toes); the held context frames and every other joint are
    the same whatever the share."""
    truth, tracks = _take(body)
    start = _perturbed(truth, PINNED)
    runs = {share: refine(start, tracks, body, LAYOUT, weights=RefineWeights(network_toes=share),
                          iterations=2, context=(3, 0)) for share in (0.0, 0.5, 1.0)}
    others = [j for j in range(24) if j not in TOES]
    for share, out in runs.items():
        np.testing.assert_array_equal(out.poses[:, others], runs[0.0].poses[:, others])
        np.testing.assert_array_equal(out.poses[:3], start.poses[:3])
        np.testing.assert_allclose(out.poses[3:, TOES], share * start.poses[3:, TOES], rtol=0, atol=1e-15)
    half = _angles(runs[0.5], start)[3:, TOES]
    np.testing.assert_allclose(half, 0.5 * np.degrees(np.linalg.norm(start.poses[3:, TOES], axis=-1)), atol=1e-9)


def test_an_occluded_plate_changes_nothing_outside_its_chain(body):
    """The left hand plate hidden in frames 10-19: the frames outside the shared-linearisation
    runs that touch them come out exactly as with it, and in the hidden frames every joint
    outside its chain too."""
    truth, tracks = _take(body)
    start = _perturbed(truth, [j for j in PINNED if j != J["left_wrist"]])
    full = refine(start, tracks, body, LAYOUT, weights=FIT, iterations=6)
    hidden = tracks.valid.copy()
    hidden[10:20, tracks.names.index("l_hand")] = False
    occluded = RigidBodyTracks(tracks.names, tracks.fps, tracks.positions, tracks.quaternions, hidden)
    out = refine(start, occluded, body, LAYOUT, weights=FIT, iterations=6)
    share = share_frames(tracks.fps)
    assert share > 1        # the runs are what this test has to step around
    seen = np.r_[0:10 // share * share, -(-20 // share) * share:30]
    np.testing.assert_allclose(out.poses[seen], full.poses[seen], atol=1e-9)
    np.testing.assert_allclose(out.trans[seen], full.trans[seen], atol=1e-12)
    chain = PlateProblem(body, LAYOUT).chains[LAYOUT.names.index("l_hand")]
    outside = [j for j in range(24) if j not in chain]
    assert np.degrees(geodesic_angle(axis_angle_to_quat(out.poses[10:20, outside]),
                                     axis_angle_to_quat(full.poses[10:20, outside]))).max() < 0.01
    assert np.abs(out.trans - full.trans).max() < 1e-5
    assert np.isnan(out.metadata["refine"]["residual_mm"][10:20, tracks.names.index("l_hand")]).all()


def test_a_joint_a_gap_leaves_unseen_is_bridged_from_the_frames_either_side(body):
    """The hand plate hidden in frames 10-19 and the network's left wrist 30° off everywhere:
    where the plate is seen the fit corrects the wrist; in the gap nothing sees it, and it is
    the slerp between the corrected frames 9 and 20 (docs/refine.md, "Gaps"), not the network's."""
    truth, tracks = _take(body)
    start = _perturbed(truth, [J["left_wrist"]], deg=30.0, trans_m=0.0)
    hidden = tracks.valid.copy()
    hidden[10:20, tracks.names.index("l_hand")] = False
    occluded = RigidBodyTracks(tracks.names, tracks.fps, tracks.positions, tracks.quaternions, hidden)
    out = refine(start, occluded, body, LAYOUT, weights=FIT, iterations=6)
    wrist = J["left_wrist"]
    assert _angles(start, truth)[:, wrist].min() > 20.0
    err = _angles(out, truth)[:, wrist]
    assert err[[9, 20]].max() < 0.5
    assert err[10:20].max() < 0.5     # the truth's own wrist is 0.23° off the slerp at most


def test_a_stretch_the_fit_settled_wrong_is_reseeded_from_its_neighbours(body, monkeypatch):
    """The network's left shoulder 150° off in frames 12-19 of noise-free plates: three iterations
    settle there with the arm's plates rejected, and more iterations do not get out (6: still
    ~90° off); re-seeded from the frames either side before polishing, it comes back (default
    weights; docs/refine.md, "Re-seeding")."""
    import rbm_addon.refine as refine_module

    truth, tracks = _take(body, frames=40)
    start = SmplMotion(truth.betas, truth.poses.copy(), truth.trans.copy(), 60.0)
    shoulder = J["left_shoulder"]
    kick = axis_angle_to_quat(np.radians(150.0) * np.array([0.0, 1.0, 0.0]))
    start.poses[12:20, shoulder] = quat_to_axis_angle(quat_multiply(axis_angle_to_quat(start.poses[12:20, shoulder]), kick))
    out = refine(start, tracks, body, LAYOUT)
    assert out.metadata["refine_reseeded"] >= 8
    assert _angles(out, truth)[12:20, shoulder].mean() < 25.0
    longer = refine(start, tracks, body, LAYOUT, iterations=6, polish=0)
    assert longer.metadata["refine_reseeded"] == 0 and _angles(longer, truth)[12:20, shoulder].mean() > 60.0
    monkeypatch.setattr(refine_module, "RESEED_MAX_S", 0.0)        # no stretch short enough
    stuck = refine(start, tracks, body, LAYOUT)
    assert stuck.metadata["refine_reseeded"] == 0
    assert _angles(stuck, truth)[12:20, shoulder].mean() > 60.0


def test_partial_capture_fits_what_it_has_and_leaves_the_rest_at_the_prior(body):
    """Only the head, chest and legs are tracked (the arm plates are absent from the take)."""
    truth, tracks = _take(body)
    keep = ["head", "chest", "l_thigh", "l_shin", "l_foot", "r_thigh", "r_shin", "r_foot"]
    cols = [tracks.names.index(n) for n in keep]
    part = RigidBodyTracks(keep, tracks.fps, tracks.positions[:, cols], tracks.quaternions[:, cols],
                           tracks.valid[:, cols])
    start = _perturbed(truth, PINNED)
    out = refine(start, part, body, LAYOUT, weights=FIT, iterations=6)
    legs = [J[n] for n in ("left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle")]
    assert _angles(out, truth)[:, legs].max() < 0.5
    # No plate left rides on the elbows and wrists: they stay exactly where the network put them.
    arms = [J[n] for n in ("left_elbow", "left_wrist", "right_elbow", "right_wrist")]
    np.testing.assert_array_equal(out.poses[:, arms], start.poses[:, arms])
    assert np.isnan(out.metadata["refine"]["residual_mm"][:, LAYOUT.names.index("l_hand")]).all()


def test_context_frames_are_held_and_the_block_is_refined(body):
    """Refining a block with already refined neighbours: the context frames do not move."""
    truth, tracks = _take(body, frames=40)
    start = _perturbed(truth, PINNED)
    out = refine(start, tracks, body, LAYOUT, iterations=3, context=(5, 3))
    np.testing.assert_array_equal(out.poses[:5], start.poses[:5])
    np.testing.assert_array_equal(out.poses[-3:], start.poses[-3:])
    np.testing.assert_array_equal(out.trans[:5], start.trans[:5])
    assert _angles(out, truth)[5:-3][:, PINNED].mean() < 0.25 * _angles(start, truth)[5:-3][:, PINNED].mean()


def test_smoother_keeps_lines_and_removes_jitter():
    t = np.arange(200.0)[:, None]
    line = np.concatenate([0.3 + 0.01 * t, 2 - 0.002 * t], axis=1)
    np.testing.assert_allclose(smooth(line, 60.0, 8.0), line, atol=1e-9)
    noise = np.random.default_rng(0).normal(size=(2000, 3))
    assert np.std(np.diff(smooth(noise, 60.0, 8.0), 3, axis=0)) < 0.1 * np.std(np.diff(noise, 3, axis=0))
    slow = np.sin(2 * np.pi * t / 60.0)                       # 1 Hz passes almost untouched
    assert np.abs(smooth(slow, 60.0, 8.0) - slow).max() < 0.01


def test_a_polishing_step_smooths_its_correction_only():
    """``smooth_correction``: a motion that the step left alone comes back as it was (its own
    jitter kept, not smoothed again); a correction of 10° on frames 100-109 is smoothed (its
    edges softened and spread to its neighbours), and frames far from it keep their motion."""
    from rbm_addon.refine import smooth_correction

    rng = np.random.default_rng(4)
    pose = 0.3 * np.sin(np.arange(300)[:, None, None] / 20.0 + rng.uniform(0, 6, (1, 24, 3)))
    pose += rng.normal(size=pose.shape) * 0.01                   # jitter the step must not touch
    trans = rng.normal(size=(300, 3)) * 0.01
    active, free = [1, 2, 16], np.ones(300, dtype=bool)
    same_pose, same_trans = smooth_correction(pose, trans, pose, trans, active, 60.0, 12.0, free)
    np.testing.assert_allclose(same_pose, pose, atol=1e-12)
    np.testing.assert_allclose(same_trans, trans, atol=1e-15)
    kicked = pose.copy()
    kick = axis_angle_to_quat(np.array([np.radians(10.0), 0, 0]))
    kicked[100:110, 16] = quat_to_axis_angle(quat_multiply(axis_angle_to_quat(pose[100:110, 16]), kick))
    out, _ = smooth_correction(pose, trans, kicked, trans, active, 60.0, 12.0, free)
    moved = np.degrees(geodesic_angle(axis_angle_to_quat(out[:, 16]), axis_angle_to_quat(pose[:, 16])))
    assert abs(moved[104] - 10.0) < 1.0 and moved[100] < 9.0 and moved[97] > 0.1   # edges smoothed, spread
    assert moved[:60].max() < 1e-3 and moved[160:].max() < 1e-3       # far frames as they were


def test_refine_smooths_noisy_plates(body):
    """Plates with 1 mm / 0.5° white noise: the refined motion's joints jitter far less than a
    per-frame fit's (the temporal step), and stay close to the truth."""
    truth, tracks = _take(body, frames=90)
    rng = np.random.default_rng(5)
    pos = tracks.positions + rng.normal(size=tracks.positions.shape) * 0.001
    noise = axis_angle_to_quat(rng.normal(size=tracks.positions.shape) * np.radians(0.5))
    noisy = RigidBodyTracks(tracks.names, 60.0, pos, quat_multiply(tracks.quaternions, noise), tracks.valid)
    start = _perturbed(truth, PINNED)
    per_frame = refine(start, noisy, body, LAYOUT, iterations=4, weights=RefineWeights(smooth_hz=0))
    smoothed = refine(start, noisy, body, LAYOUT, iterations=4)

    def jitter(m):
        return np.abs(np.diff(body.forward(m.betas, m.poses, m.trans, vertex_ids=[0]).joints, 3, axis=0)).mean()

    assert jitter(smoothed) < 0.5 * jitter(per_frame)
    assert _angles(smoothed, truth)[:, PINNED].mean() < _angles(per_frame, truth)[:, PINNED].mean() + 0.3


def test_bad_arguments_are_clear_errors(body):
    truth, tracks = _take(body, frames=5)
    with pytest.raises(RbmInputError, match="fps"):
        refine(SmplMotion(truth.betas, truth.poses, truth.trans, 30.0), tracks, body, LAYOUT)
    with pytest.raises(RbmInputError, match="frames"):
        refine(SmplMotion(truth.betas, truth.poses[:3], truth.trans[:3], 60.0), tracks, body, LAYOUT)
    with pytest.raises(RbmInputError, match="loss"):
        refine(truth, tracks, body, LAYOUT, weights=RefineWeights(loss="square"))


def test_weights_parse_from_text_and_refuse_what_they_cannot_be():
    w = RefineWeights.parse("smooth_hz=8, anatomy=4,beta_iterations=1,loss=huber")
    assert (w.smooth_hz, w.anatomy, w.beta_iterations, w.loss) == (8.0, 4.0, 1, "huber")
    assert isinstance(w.beta_iterations, int) and w.prior_deg == RefineWeights().prior_deg
    assert RefineWeights.parse("") == RefineWeights()
    for bad, message in (("smoothhz=8", "smooth_hz"), ("anatomy", "name=value"),
                         ("anatomy=four", "not a valid float"), ("beta_iterations=1.5", "not a valid int"),
                         ("plate_sigma=3", "name among"), ("prior_deg=-1", "positive"),
                         ("loss=square", "cauchy")):
        with pytest.raises(RbmInputError, match=message):
            RefineWeights.parse(bad)
