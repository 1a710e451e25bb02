"""The action model and the goal model of a keyframe skill (paper, Sec. III).

:class:`ActionModel` is a Gaussian HMM over action keyframes expressed in the target object's
frame, by default 7-D poses ``x = [x, y, z, qw, qx, qy, qz]``, otherwise of the layout the
environment declares (:class:`keyframe_lfd.layout.KeyframeLayout`: a pose, possibly without
orientation, plus extra dimensions such as a gripper command); it executes the skill
(``sample`` and ``optimalPath``, Sec. III-C). :class:`GoalModel` is a Gaussian HMM over the goal
keyframes (71-D from the perception) extracted at each keyframe; it monitors an execution by
thresholding ``log p(Q; theta_G)`` at ``tau_s`` (:attr:`GoalModel.threshold`).

Both are learned with :func:`keyframe_lfd.hmm.select_by_bic` (Baum-Welch, 10 restarts per state
count, the state count chosen by BIC); :func:`learn_models` learns both from demonstrations.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from keyframe_lfd import geometry
from keyframe_lfd.geometry import check_pose, check_poses
from keyframe_lfd.hmm import GaussianHMM, check_sequences, select_by_bic
from keyframe_lfd.io import floats_from_json, read_json, write_json
from keyframe_lfd.layout import POSE, KeyframeLayout

__all__ = ["ActionModel", "Calibration", "GoalModel", "learn_models"]

_ACTION_FORMAT = "keyframe_lfd.ActionModel"
_GOAL_FORMAT = "keyframe_lfd.GoalModel"
_FORMAT_VERSION = 1
#: Baum-Welch's convergence per observation for every model learned here (the initial action and
#: goal models, each relearning): learning then grows about linearly with the data, with the
#: same outcomes (docs/decisions/hmm.md, "Baum-Welch convergence per observation"). None: the
#: absolute ``tol`` of :class:`keyframe_lfd.hmm.GaussianHMM`.
TOL_PER_OBSERVATION = 1e-4
_log = logging.getLogger(__name__)


def _check_format(d: dict, name: str) -> None:
    if d.get("format") != name:
        raise ValueError(f"expected a {name} file, got format {d.get('format')!r}")
    if d.get("format_version") != _FORMAT_VERSION:
        raise ValueError(
            f"{name}: expected format_version {_FORMAT_VERSION}, got {d.get('format_version')!r}"
        )


@dataclass(frozen=True, eq=False)
class ActionModel:
    """An HMM over object-frame end-effector keyframes.

    Build it with :meth:`learn`. Quaternions (where the layout has them) are put on one
    hemisphere before fitting (:func:`keyframe_lfd.geometry.align_sequences`), so every state's
    Gaussian sees ``q`` and never ``-q``; samples drawn from it stay on that hemisphere and can be
    fed back to :meth:`learn` (self-improvement does).

    Attributes
    ----------
    hmm : GaussianHMM
        The fitted HMM over D = ``layout.dim`` columns.
    min_path_length : int
        The executed state path has at least this many states: the fewest keyframes of any
        demonstration it was learned from (see :meth:`path`).
    layout : KeyframeLayout
        The columns of a keyframe (default: the 7-D pose, :data:`keyframe_lfd.layout.POSE`).
    """

    hmm: GaussianHMM
    min_path_length: int = 1
    layout: KeyframeLayout = POSE

    @classmethod
    def learn(
        cls,
        action_demos: Sequence[np.ndarray],
        random_state: np.random.Generator | int | None = 0,
        n_states: Iterable[int] = range(1, 9),
        n_restarts: int = 10,
        covariance_type: str = "diag",
        reg_covar: float = 1e-6,
        tol_per_observation: float | None = TOL_PER_OBSERVATION,
        layout: KeyframeLayout = POSE,
        topology: str = "ergodic",
    ) -> ActionModel:
        """Learn from action demonstrations (``theta_A <- BWA(D_A)``, BIC over ``n_states``).

        Parameters
        ----------
        action_demos : list of array, each shape (m_d, D)
            Keyframes in the object frame, D = ``layout.dim`` (7 by default); quaternions need
            not be unit or sign-consistent.
        random_state : int, Generator or None
        n_states, n_restarts, covariance_type, reg_covar
            See :func:`keyframe_lfd.hmm.select_by_bic`. ``reg_covar`` is in metres^2 and
            quaternion units^2: the default 1e-6 floors each spread at 1 mm / ~0.1 degree.
        tol_per_observation : float or None
            Baum-Welch convergence per observation (:data:`TOL_PER_OBSERVATION`; see
            :class:`keyframe_lfd.hmm.GaussianHMM`); None: the absolute default ``tol``.
        layout : KeyframeLayout
        topology : {"ergodic", "left-right"}
            The HMM's transitions (:class:`keyframe_lfd.hmm.GaussianHMM`); the paper's skills
            are ergodic.

        Notes
        -----
        Diagonal by default (the paper does not say): a full covariance costs BIC so many
        parameters that, with ~10 demonstrations, it merges distinct keyframes
        (docs/decisions/action-model.md, "Action model: diagonal covariances"); ``"full"`` is for
        large sets.
        """
        demos = [layout.check(d, name=f"action_demos[{i}]") for i, d in enumerate(action_demos)]
        if not demos:
            raise ValueError("action_demos: expected at least one demonstration, got none")
        demos = [layout.project(d) for d in layout.align(demos)]
        hmm = select_by_bic(
            demos,
            n_states=n_states,
            n_restarts=n_restarts,
            random_state=random_state,
            covariance_type=covariance_type,
            reg_covar=reg_covar,
            tol_per_observation=tol_per_observation,
            topology=topology,
        )
        return cls(hmm=hmm, min_path_length=min(len(d) for d in demos), layout=layout)

    def path(self) -> list[int]:
        """The state path that is executed: the most likely path from a prior to a terminal state.

        Among paths with at least :attr:`min_path_length` states (the paper: unconstrained), so
        that a state that is both a prior and a terminal state cannot make a one-state path tie
        with the whole skill (docs/decisions/action-model.md, "Executed path: at least as long as
        the shortest demonstration").
        """
        return self.hmm.most_likely_path(min_length=self.min_path_length)

    def sample(
        self, scale: float = 1.0, rng: np.random.Generator | int | None = None
    ) -> np.ndarray:
        """The paper's ``sample`` procedure with step size ``lambda = scale``.

        Draws from N(mu_i, scale * Sigma_i) along the most likely state path and projects each
        keyframe's pose onto SE(3) (normalises its quaternion, where the layout has one).

        Returns
        -------
        array, shape (m, D)
            Object-frame keyframes with unit quaternions.
        """
        return self.layout.project(self.hmm.sample(scale=scale, rng=rng, path=self.path()))

    def mean_keyframes(self) -> np.ndarray:
        """The paper's ``optimalPath``: the state means along the most likely path, (m, D)."""
        return self.layout.project(self.hmm.mean_path(self.path()))

    @staticmethod
    def to_robot_frame(
        keyframes: np.ndarray, object_pose: np.ndarray, layout: KeyframeLayout = POSE
    ) -> np.ndarray:
        """Object-frame keyframes (m, D) -> execution keyframes (m, D) in the robot frame.

        Both are checked (:meth:`KeyframeLayout.check`, :meth:`KeyframeLayout.check_frames`):
        the object pose (the frames' poses, for a layout of several) comes from an environment,
        the keyframes may come from a user.
        """
        if layout.is_pose:
            return geometry.to_robot_frame(
                check_poses(keyframes, "keyframes"), check_pose(object_pose, "object_pose")
            )
        return layout.to_robot_frame(
            layout.check(keyframes, "keyframes"), layout.check_frames(object_pose, "object_pose")
        )

    def coverage(self) -> float:
        """Sum of the determinants of the emission covariances (Sec. V-A)."""
        return self.hmm.coverage()

    @property
    def n_states(self) -> int:
        return self.hmm.n_states

    def to_dict(self) -> dict:
        return {
            "format": _ACTION_FORMAT,
            "format_version": _FORMAT_VERSION,
            "hmm": self.hmm.to_dict(),
            "min_path_length": self.min_path_length,
            "layout": self.layout.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> ActionModel:
        """The model of :meth:`to_dict`; a file without a layout (written before layouts) holds
        7-D poses."""
        _check_format(d, _ACTION_FORMAT)
        layout = KeyframeLayout.from_dict(d.get("layout"))
        hmm = GaussianHMM.from_dict(d["hmm"])
        if hmm.n_features != layout.dim:
            raise ValueError(
                f"{_ACTION_FORMAT}: the HMM has {hmm.n_features} columns, the layout "
                f"{layout.names} {layout.dim}"
            )
        return cls(hmm=hmm, min_path_length=d.get("min_path_length", 1), layout=layout)

    def save(self, path: str | os.PathLike) -> None:
        """Write as versioned JSON, atomically."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> ActionModel:
        return cls.from_dict(read_json(path))


@dataclass(frozen=True, eq=False)
class Calibration:
    """How a goal threshold was set from the demonstrations.

    Attributes
    ----------
    loo_log_likelihoods : array, shape (n_demos,)
        log p(Z^d) of each demonstration under a model learned without it.
    margin : float
        In robust standard deviations (1.4826 MAD) of ``loo_log_likelihoods`` (``"fence"``).
    threshold : float
    rule : str
        ``"contrast"``: ``contrast`` of the way from ``median(loo)`` to ``median(null)``;
        ``"fence"``:
        ``median(loo) - margin * 1.4826 * MAD(loo)``. See :meth:`GoalModel.calibrate_threshold`.
    null_log_likelihoods : array, shape (n_demos,), or None
        log p(N^d) of each demonstration's "nothing happened" sequence (its first goal keyframe
        repeated) under the same held-out model; computed for both rules.
    """

    loo_log_likelihoods: np.ndarray
    margin: float
    threshold: float
    rule: str = "fence"
    null_log_likelihoods: np.ndarray | None = None
    contrast: float = 0.5


CALIBRATION_RULES = ("contrast", "fence")
#: The contrast rule's fraction (docs/decisions/goal-model.md, "Goal threshold: contrast = 0.3").
DEFAULT_CONTRAST = 0.3
#: Held-out folds of the goal threshold's calibration (leave-one-out up to this many demos).
DEFAULT_FOLDS = 10
#: How the goal model scores hidden entries (see GoalModel, "Features hidden by the robot").
MISSING_RULE = "expected"


def _check_calibration(
    n_demos: int, margin: float, contrast: float, rule: str, folds: int | None
) -> None:
    """Refuse the settings :meth:`GoalModel.calibrate_threshold` cannot calibrate with."""
    if n_demos < 2:
        raise ValueError(f"calibration needs at least 2 demonstrations, got {n_demos}")
    if not margin >= 0:
        raise ValueError(f"margin: expected >= 0, got {margin}")
    if not 0 < contrast <= 1:
        raise ValueError(f"contrast: expected in (0, 1], got {contrast}")
    if rule not in CALIBRATION_RULES:
        raise ValueError(f"rule: expected one of {CALIBRATION_RULES}, got {rule!r}")
    if folds is not None and (int(folds) != folds or folds < 2):
        raise ValueError(f"folds: expected an integer >= 2 or None, got {folds!r}")


def _held_out_log_likelihoods(
    model: GaussianHMM,
    z: list[np.ndarray],
    folds: int | None,
    random_state: np.random.Generator | int | None,
    n_restarts: int,
) -> tuple[np.ndarray, np.ndarray]:
    """``loo_d = log p(Z^d)`` and ``null_d = log p(N^d)`` of each standardised demonstration
    ``z[d]`` under an HMM built like ``model`` and fitted without d's fold (folds: see
    :meth:`GoalModel.calibrate_threshold`)."""
    k = len(z) if folds is None else min(int(folds), len(z))
    held = [[i for i in range(len(z)) if i % k == f] for f in range(k)]
    rests = [[s for j, s in enumerate(z) if j % k != f] for f in range(k)]
    n = min(model.n_states, min(sum(len(s) for s in rest) for rest in rests))
    loo = np.empty(len(z))
    null = np.empty(len(z))
    for idx, rest in zip(held, rests, strict=True):
        hmm = GaussianHMM(
            n,
            covariance_type=model.covariance_type,
            reg_covar=model.reg_covar,
            random_state=random_state,
            tol_per_observation=model.tol_per_observation,
            topology=model.topology,
        ).fit(rest, n_restarts=n_restarts)
        for i in idx:
            loo[i], null[i] = hmm.log_likelihoods(
                [z[i], np.repeat(z[i][:1], len(z[i]), axis=0)], missing=MISSING_RULE
            )
    return loo, null


def _threshold_by_rule(
    loo: np.ndarray, null: np.ndarray, rule: str, margin: float, contrast: float
) -> tuple[float, str]:
    """``tau_s`` from the held-out scores by ``rule`` and the rule it used (``"contrast"``
    falls back to ``"fence"``; no finite ``loo`` gives -inf): see
    :meth:`GoalModel.calibrate_threshold`."""
    finite = loo[np.isfinite(loo)]
    if len(finite) == 0:
        return -math.inf, rule
    centre = float(np.median(finite))
    if rule == "contrast":
        null_centre = float(np.median(null))
        if np.isfinite(null_centre) and null_centre < centre:
            return centre - contrast * (centre - null_centre), "contrast"
        _log.warning(
            "goal calibration: the nothing-happened sequences (median %.1f) are not less "
            "likely than the demonstrations (median %.1f); using the fence rule",
            null_centre,
            centre,
        )
    spread = 1.4826 * float(np.median(np.abs(finite - centre)))
    if spread == 0.0:
        spread = float(finite.std())
    return centre - margin * spread, "fence"


@dataclass(frozen=True, eq=False)
class GoalModel:
    """An HMM over standardised 71-D goal keyframes, and the success threshold ``tau_s``.

    The features have wildly different scales (point counts in the thousands, metres, angles,
    colours and histogram fractions in [0, 1]), so they are standardised with the mean and
    spread of the demonstrations' goal keyframes; the spread is floored at ``min_std`` (in the
    feature's own unit) so that a feature constant over the demonstrations (an always-empty
    histogram bin) does not turn a tiny deviation into an enormous one. The transform is kept
    with the model.

    Emission covariances are diagonal by default (about 10 observations per state are far too
    few for a 71x71 covariance); ``reg_covar`` (standardised units) floors each variance; its
    default 0.03: docs/decisions/goal-model.md, "Goal model: reg_covar = 0.03".

    Features hidden by the robot
    ----------------------------
    Features the robot's own arm hid from the camera
    (:attr:`keyframe_lfd.perception.Percept.hidden`) are NaN in the goal keyframe and integrated
    out, in the demonstrations and in the executions scored; a NaN that is not hidden is an
    object the perception did not find, a failure (``-inf``). A hidden entry is scored at its
    expected log-density under each state (``missing="expected"`` of
    :meth:`keyframe_lfd.hmm.GaussianHMM.log_likelihood`), so that hiding neither raises nor
    lowers a score on average against ``tau_s`` (docs/decisions/goal-model.md, "Goal model: hidden
    features scored at their expected log-density").

    Attributes
    ----------
    hmm : GaussianHMM
        Fitted on the standardised keyframes.
    mean : array, shape (D,)
    scale : array, shape (D,)
    threshold : float
        ``tau_s``: an execution succeeds if ``log_likelihood(Q) > threshold``.
    calibration : Calibration or None
        How the threshold was calibrated, if it was.
    """

    hmm: GaussianHMM
    mean: np.ndarray
    scale: np.ndarray
    threshold: float
    calibration: Calibration | None = field(default=None, compare=False)

    @classmethod
    def learn(
        cls,
        goal_demos: Sequence[np.ndarray],
        random_state: np.random.Generator | int | None = 0,
        threshold: float | None = None,
        margin: float = 3.0,
        rule: str = "contrast",
        contrast: float = DEFAULT_CONTRAST,
        n_states: Iterable[int] = range(1, 9),
        n_restarts: int = 10,
        covariance_type: str = "diag",
        reg_covar: float = 3e-2,
        min_std: float = 1e-2,
        folds: int | None = DEFAULT_FOLDS,
        tol_per_observation: float | None = TOL_PER_OBSERVATION,
        topology: str = "ergodic",
    ) -> GoalModel:
        """Learn from goal demonstrations (``theta_G <- BWA(D_G)``) and set the threshold.

        Parameters
        ----------
        goal_demos : list of array, each shape (m_d, D)
            Goal keyframes of the demonstrations (D = 71 from the perception); NaN entries are
            features the robot hid (see "Features hidden by the robot").
        random_state : int, Generator or None
        threshold : float, optional
            An explicit ``tau_s`` (the paper hand-set -600 for its features). If None, it is
            calibrated from the demonstrations: see :meth:`calibrate_threshold`.
        margin : float
            Calibration margin in robust standard deviations of the held-out log-likelihoods,
            for ``rule="fence"`` (see :meth:`calibrate_threshold`).
        rule : {"contrast", "fence"}
            How the threshold is calibrated; see :meth:`calibrate_threshold`.
        contrast : float
            For ``rule="contrast"``; see :meth:`calibrate_threshold`.
        n_states, n_restarts, covariance_type, reg_covar
            See :func:`keyframe_lfd.hmm.select_by_bic`.
        min_std : float
            Floor on each feature's spread, in the feature's unit.
        folds : int or None
            Held-out folds of the threshold calibration (see :meth:`calibrate_threshold`).
        tol_per_observation : float, optional
            Baum-Welch convergence per observation, for the model and the held-out models (see
            :class:`keyframe_lfd.hmm.GaussianHMM`); None: the absolute default ``tol``.
        topology : {"ergodic", "left-right"}
            The HMM's transitions, of the model and of the held-out models.
        """
        demos = check_sequences(goal_demos, allow_missing=True)
        if len(demos) < 2 and threshold is None:
            raise ValueError(
                f"calibrating a threshold needs at least 2 demonstrations, got {len(demos)}; "
                "pass threshold= explicitly"
            )
        X = np.concatenate(demos)
        if np.isnan(X).any():
            seen = ~np.isnan(X).all(axis=0)  # a feature never seen: mean 0, spread min_std
            mean = np.where(seen, np.nanmean(np.where(seen, X, 0.0), axis=0), 0.0)
            scale = np.maximum(
                np.where(seen, np.nanstd(np.where(seen, X, 0.0), axis=0), 0), min_std
            )
        else:
            mean = X.mean(axis=0)
            scale = np.maximum(X.std(axis=0), min_std)
        z = [(d - mean) / scale for d in demos]
        hmm = select_by_bic(
            z,
            n_states=n_states,
            n_restarts=n_restarts,
            random_state=random_state,
            covariance_type=covariance_type,
            reg_covar=reg_covar,
            tol_per_observation=tol_per_observation,
            topology=topology,
        )
        model = cls(
            hmm=hmm,
            mean=mean,
            scale=scale,
            threshold=-math.inf if threshold is None else float(threshold),
        )
        if threshold is None:
            cal = model.calibrate_threshold(
                demos,
                margin=margin,
                rule=rule,
                contrast=contrast,
                random_state=random_state,
                n_restarts=n_restarts,
                folds=folds,
            )
            model = replace(model, threshold=cal.threshold, calibration=cal)
        return model

    def calibrate_threshold(
        self,
        goal_demos: Sequence[np.ndarray],
        margin: float = 3.0,
        random_state: np.random.Generator | int | None = 0,
        n_restarts: int = 10,
        rule: str = "contrast",
        contrast: float = DEFAULT_CONTRAST,
        folds: int | None = DEFAULT_FOLDS,
    ) -> Calibration:
        """Set ``tau_s`` from the demonstrations alone, by held-out demonstrations.

        For each demonstration d, an HMM with this model's state count, covariance type and
        regularisation is learned on the other demonstrations (in this model's standardised
        coordinates; with ``folds``, on the demonstrations outside d's fold). It scores two
        sequences the model has not seen:

        * ``loo_d = log p(Z^d)``, the held-out demonstration: what a success looks like to the
          model;
        * ``null_d = log p(N^d)``, where ``N^d`` repeats the demonstration's *first* goal
          keyframe at every keyframe: the scene as it was before the object was touched, seen
          throughout. This is the execution in which nothing happened (the lid never moved, no
          pellet left the cup), the failure every skill has, built from the demonstrations
          themselves.

        Rules (``rule``):

        ``"contrast"`` (default)
            ``tau = median_d(loo_d) - contrast * (median_d(loo_d) - median_d(null_d))``: a fixed
            fraction of the way, in log-likelihood, from a typical unseen success to a typical
            nothing-happened execution (``contrast = 0.5``: halfway). It follows the scale of
            the skill: where success and failure look very different the gate is wide, where
            they look alike it is narrow. If the null sequences are not less likely than the
            demonstrations (nothing to contrast) it falls back to ``"fence"``.
        ``"fence"``
            ``tau = median_d(loo_d) - margin * 1.4826 * MAD_d(loo_d)``: a robust three-sigma
            lower fence on the held-out scores (1.4826 MAD estimates a standard deviation; if
            the MAD is 0 the standard deviation is used). Robust statistics because one
            demonstration the others do not explain well is common and scores hundreds of nats
            below the rest.

        Why ``"contrast"`` is the default and ``contrast = 0.3``: docs/decisions/goal-model.md,
        "Goal threshold: the contrast rule" and "Goal threshold: contrast = 0.3". Held-out models
        see one demonstration fewer than the final model, so the threshold errs towards accepting.

        Folds: with ``folds = k`` demonstration ``d`` (0-based) is in fold ``d mod k`` and one
        model is refitted per fold, on the other folds' demonstrations in their order: k models,
        whatever the number of demonstrations (leave-one-out's cost grows with its square). With
        at most k demonstrations this *is* leave-one-out, number for number
        (docs/decisions/goal-model.md, "Goal threshold: 10 calibration folds").

        Parameters
        ----------
        goal_demos : list of array, each shape (m_d, D)
            At least 2 demonstrations.
        margin : float
            In robust standard deviations of the held-out log-likelihoods, >= 0 (``"fence"``).
        rule : {"contrast", "fence"}
        contrast : float
            In (0, 1], for ``"contrast"``.
        folds : int or None
            ``k >= 2`` held-out folds; None: leave-one-out (one fold per demonstration).

        Returns
        -------
        Calibration
        """
        demos = check_sequences(goal_demos, self.n_features, allow_missing=True)
        _check_calibration(len(demos), margin, contrast, rule, folds)
        z = [self.standardise(d) for d in demos]
        loo, null = _held_out_log_likelihoods(self.hmm, z, folds, random_state, n_restarts)
        tau, used = _threshold_by_rule(loo, null, rule, margin, contrast)
        return Calibration(
            loo_log_likelihoods=loo,
            margin=float(margin),
            threshold=float(tau),
            rule=used,
            null_log_likelihoods=null,
            contrast=float(contrast),
        )

    @property
    def n_features(self) -> int:
        return int(self.mean.shape[0])

    def standardise(self, Q: np.ndarray) -> np.ndarray:
        """(Q - mean) / scale, shape (m, D)."""
        return (np.asarray(Q, dtype=float) - self.mean) / self.scale

    def log_likelihood(self, Q: np.ndarray, hidden: np.ndarray | None = None) -> float:
        """log p(Q; theta_G) including the terminal probabilities.

        Parameters
        ----------
        Q : array, shape (p, D)
            The goal observations at each execution keyframe. A NaN entry that ``hidden`` does
            not cover (the perception could not see the object) makes the observation
            impossible under the model: ``-inf``.
        hidden : array of bool, shape (p, D), optional
            Entries the robot hid from the camera: integrated out (see "Features hidden by the
            robot"). Default: none. A sequence with nothing observed at all scores ``-inf``:
            there is no evidence that it succeeded.
        """
        Q = np.asarray(Q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != self.n_features or Q.shape[0] == 0:
            raise ValueError(f"Q: expected shape (p >= 1, {self.n_features}), got {Q.shape}")
        if hidden is None:
            if not np.isfinite(Q).all():  # not seen (NaN) or not a number (inf)
                return -math.inf
            z = self.standardise(Q)
        else:
            hidden = np.asarray(hidden, dtype=bool)
            if hidden.shape != Q.shape:
                raise ValueError(
                    f"hidden: expected shape {Q.shape} (that of Q), got {hidden.shape}"
                )
            if np.isinf(Q).any() or np.isnan(Q[~hidden]).any() or hidden.all():
                return -math.inf  # not seen, or nothing seen at all: no evidence of success
            z = self.standardise(Q)
            z[hidden] = np.nan
        if np.isinf(z).any():  # an overflow: the HMM's checks refuse it, as they say
            return self.hmm.log_likelihood(z, missing=MISSING_RULE)
        # z is (p, D) floats without inf: the HMM's checks of a sequence pass, skip them
        self.hmm._check_fitted()
        return self.hmm._log_likelihood_checked(z, missing=MISSING_RULE)

    def monitor(
        self,
        Q: np.ndarray,
        hidden: np.ndarray | None = None,
        return_log_likelihood: bool = False,
    ) -> bool | tuple[bool, float]:
        """The paper's ``monitor``: the execution succeeded iff ``log p(Q; theta_G) > tau_s``.

        Parameters
        ----------
        Q : array, shape (p, D)
            The goal observations at each execution keyframe (see :meth:`log_likelihood`).
        hidden : array of bool, shape (p, D), optional
            Entries the robot hid (see :meth:`log_likelihood`).
        return_log_likelihood : bool
            Also return ``log p(Q; theta_G)``.

        Returns
        -------
        verdict : bool
        log_likelihood : float
            Only with ``return_log_likelihood``.
        """
        ll = self.log_likelihood(Q, hidden)
        verdict = bool(ll > self.threshold)
        return (verdict, ll) if return_log_likelihood else verdict

    def with_threshold(self, threshold: float) -> GoalModel:
        """A copy with an explicit ``tau_s``."""
        return replace(self, threshold=float(threshold))

    def to_dict(self) -> dict:
        cal = None
        if self.calibration is not None:
            cal = {
                "loo_log_likelihoods": self.calibration.loo_log_likelihoods.tolist(),
                "margin": self.calibration.margin,
                "threshold": self.calibration.threshold,
                "rule": self.calibration.rule,
                "null_log_likelihoods": None
                if self.calibration.null_log_likelihoods is None
                else self.calibration.null_log_likelihoods.tolist(),
                "contrast": self.calibration.contrast,
            }
        return {
            "format": _GOAL_FORMAT,
            "format_version": _FORMAT_VERSION,
            "hmm": self.hmm.to_dict(),
            "mean": self.mean.tolist(),
            "scale": self.scale.tolist(),
            "threshold": self.threshold,
            "calibration": cal,
        }

    @classmethod
    def from_dict(cls, d: dict) -> GoalModel:
        _check_format(d, _GOAL_FORMAT)
        cal = d.get("calibration")
        calibration = None
        if cal is not None:
            calibration = Calibration(
                loo_log_likelihoods=floats_from_json(cal["loo_log_likelihoods"]),
                margin=float(cal["margin"]),
                threshold=float(cal["threshold"]),
                rule=str(cal.get("rule", "fence")),
                null_log_likelihoods=None
                if cal.get("null_log_likelihoods") is None
                else floats_from_json(cal["null_log_likelihoods"]),
                contrast=float(cal.get("contrast", 0.5)),
            )
        threshold = d["threshold"]
        return cls(
            hmm=GaussianHMM.from_dict(d["hmm"]),
            mean=np.array(d["mean"], dtype=float),
            scale=np.array(d["scale"], dtype=float),
            threshold=-math.inf if threshold is None else float(threshold),
            calibration=calibration,
        )

    def save(self, path: str | os.PathLike) -> None:
        """Write as versioned JSON, atomically."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> GoalModel:
        return cls.from_dict(read_json(path))


class _Demonstration(Protocol):
    action_keyframes: np.ndarray
    goal_keyframes: np.ndarray


def learn_models(
    demos: Sequence[_Demonstration],
    random_state: np.random.Generator | int | None = 0,
    threshold: float | None = None,
    tol_per_observation: float | None = TOL_PER_OBSERVATION,
    layout: KeyframeLayout = POSE,
    topology: str = "ergodic",
) -> tuple[ActionModel, GoalModel]:
    """Learn the action model and the goal model from the same demonstrations (Fig. 2).

    Parameters
    ----------
    demos : sequence of Demonstration
        Anything with ``action_keyframes`` (m_d, ``layout.dim``) and ``goal_keyframes``
        (k_d, D), such as
        :class:`keyframe_lfd.dataset.Demonstration`. The action keyframes train the action
        model, the goal keyframes the goal model.
    random_state : int, Generator or None
        Seeds both (the same seed for each, as the experiments do).
    threshold : float, optional
        Explicit goal threshold ``tau_s``; calibrated from the demonstrations if None.
    tol_per_observation : float, optional
        Baum-Welch convergence per observation for both models (:data:`TOL_PER_OBSERVATION`;
        see :class:`keyframe_lfd.hmm.GaussianHMM`). None: the absolute default ``tol``.
    layout : KeyframeLayout
        The columns of the action keyframes (default: the 7-D pose).
    topology : {"ergodic", "left-right"}
        Both models' HMM transitions (:class:`keyframe_lfd.hmm.GaussianHMM`).

    Returns
    -------
    (ActionModel, GoalModel)
    """
    if len(demos) == 0:
        raise ValueError("demos: expected at least one demonstration, got none")
    action = ActionModel.learn(
        [d.action_keyframes for d in demos],
        random_state=random_state,
        tol_per_observation=tol_per_observation,
        layout=layout,
        topology=topology,
    )
    goal = GoalModel.learn(
        [d.goal_keyframes for d in demos],
        random_state=random_state,
        threshold=threshold,
        tol_per_observation=tol_per_observation,
        topology=topology,
    )
    return action, goal
