"""training/pose_prior.py: the committed prior (rbm_addon/data/pose_prior.npz) is what the script
makes from the training performers, and only from them; its robust estimators on known data."""
import numpy as np

from rbm_addon.pose_prior import PRIOR_PATH
from training import motion
from training.pose_prior import MAD_TO_SIGMA, gaussian, main, training_files


def test_training_files_hold_no_validation_or_test_performer(shared_data):
    files = training_files(f"{shared_data}/motion")
    performers = {motion.performer_of(p) for p in files}
    assert len(files) > 100
    assert not performers & set(motion.TEST_PERFORMERS + motion.VALIDATION_PERFORMERS)
    assert {motion.split_of(p) for p in performers} == {"train"}


def test_the_script_reproduces_the_committed_prior(shared_data, tmp_path):
    out = tmp_path / "prior.npz"
    assert main(["--motion", f"{shared_data}/motion", "--out", str(out)]) == 0
    with np.load(out) as made, np.load(PRIOR_PATH) as committed:
        assert sorted(made.files) == sorted(committed.files)
        for key in committed.files:
            np.testing.assert_allclose(made[key], committed[key], rtol=1e-9, atol=1e-12, err_msg=key)


def test_trimmed_gaussian_ignores_gross_outliers():
    rng = np.random.default_rng(0)
    cov = np.array([[4.0, 1.0, 0.0], [1.0, 2.0, 0.5], [0.0, 0.5, 1.0]])
    inliers = rng.multivariate_normal([1.0, -2.0, 0.5], cov, size=20000)
    outliers = rng.normal(size=(1000, 3)) * 30 + 50
    mean, est = gaussian(np.concatenate([inliers, outliers]))
    np.testing.assert_allclose(mean, [1.0, -2.0, 0.5], atol=0.06)
    # trimming at the 99 % quantile also trims 1 % of the inliers' tails: covariance within 10 %
    np.testing.assert_allclose(est, cov, atol=0.1 * np.abs(cov).max())
    plain_mean, _ = gaussian(np.concatenate([inliers, outliers]), rounds=0)
    assert np.abs(plain_mean - [1.0, -2.0, 0.5]).max() > 1.0      # untrimmed, the outliers pull it


def test_mad_scale_is_the_normal_sigma():
    x = np.random.default_rng(1).normal(size=200000) * 0.02
    assert abs(MAD_TO_SIGMA * np.median(np.abs(x)) - 0.02) < 0.0005
