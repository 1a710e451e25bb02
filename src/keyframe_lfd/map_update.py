"""The MAP update: Algorithm 1 whose action model is a posterior, the demonstrations' the prior.

Our method (``improve --method map``), in Algorithm 1's family: it samples the action model with
Eq. 1's step, executes, and is judged by the goal model alone, like Algorithm 1; what differs is
line 18, how the model is learned from what the goal model accepted, and with it line 15,
``forgetUserData``.

Algorithm 1 relearns the HMM from the demonstrations plus the accepted samples, so each accepted
sample moves a state's mean by ``1 / (n_demos + n_accepted)`` of its distance, and it drops the
demonstrations at once when ``k`` samples were accepted (a rule the paper calls ad hoc, Sec. VI,
suggesting an information measure instead). Here the demonstrations' model is a prior that the
evidence outweighs gradually. The model's structure (states, transitions, start and end
probabilities, hence the executed path) stays the demonstrations' model's; each state's Gaussian
is the posterior estimate under a normal-inverse-Wishart prior centred on that model's
Gaussian ``(mu0_s, Sigma0_s)``::

    mu_s    = (kappa mu0_s + n_s xbar_s) / (kappa + n_s)
    Sigma_s = (nu Sigma0_s + S_s + kappa n_s / (kappa + n_s) d_s d_s^T) / (nu + n_s),
    d_s = xbar_s - mu0_s

over the ``n_s`` keyframes that state ``s`` emitted in the accepted samples (a sample is drawn
along the executed path, so its keyframe ``j`` came from ``path[j]``), ``xbar_s`` their mean and
``S_s`` their scatter. ``kappa`` (:attr:`MapPrior.mean_strength`) is how many accepted
keyframes the demonstrations' mean is worth, ``nu`` (:attr:`MapPrior.cov_strength`) how many
their spread is: a small ``kappa`` lets the mean follow the first successes (what the deployed
mean path needs), a larger ``nu`` keeps the demonstrations' coverage until the accepted samples
have a spread of their own. The last term widens each state along the way its mean moved, where
success was found. A state without data keeps the prior's Gaussian exactly. A diagonal model
stays diagonal (the off-diagonal terms are dropped).

Quaternions (where the layout has them) are put on the hemisphere of the prior's mean before
averaging, and the means are projected back to unit quaternions (:meth:`KeyframeLayout.project`).
The choices and the measurements behind them: docs/decisions/map-update.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from keyframe_lfd.geometry import align_hemisphere
from keyframe_lfd.hmm import GaussianHMM
from keyframe_lfd.models import ActionModel

__all__ = ["MapPrior", "map_update"]


@dataclass(frozen=True)
class MapPrior:
    """The strengths of the demonstrations' prior, in accepted keyframes.

    Attributes
    ----------
    mean_strength : float
        ``kappa``, > 0: the pseudo-count of the prior mean.
    cov_strength : float
        ``nu``, > 0: the pseudo-count of the prior covariance.
    """

    mean_strength: float = 0.25
    cov_strength: float = 5.0

    def __post_init__(self) -> None:
        for name in ("mean_strength", "cov_strength"):
            v = getattr(self, name)
            ok = isinstance(v, int | float) and not isinstance(v, bool)
            if not (ok and math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: expected a finite value > 0, got {v!r}")


def map_update(
    prior: ActionModel, accepted: Sequence[np.ndarray], strengths: MapPrior | None = None
) -> ActionModel:
    """The action model given the accepted samples (line 18 of the MAP variant).

    Parameters
    ----------
    prior : ActionModel
        The demonstrations' model: its structure is kept, its Gaussians are the prior.
    accepted : list of array, each shape (m, D)
        The accepted samples, object frame, each drawn along ``prior.path()`` (m = its length);
        none: the prior itself.
    strengths : MapPrior, optional
        ``kappa`` and ``nu`` (default ``MapPrior()``).

    Returns
    -------
    ActionModel
        A new model with the prior's structure, layout and ``min_path_length``.

    Raises
    ------
    ValueError
        A sample that is not (m, D) for the prior's path and layout, or not valid keyframes of
        it (:meth:`KeyframeLayout.check`: not finite, a zero quaternion).
    """
    s = strengths or MapPrior()
    layout, hmm = prior.layout, prior.hmm
    path = np.asarray(prior.path())
    m, dim = len(path), layout.dim
    X = np.empty((len(accepted), m, dim))
    for i, x in enumerate(accepted):
        a = layout.check(x, name=f"accepted[{i}]")  # its columns, finite
        if len(a) != m:
            raise ValueError(
                f"accepted[{i}]: expected shape ({m}, {dim}) (the prior's path, its layout), "
                f"got {a.shape}"
            )
        X[i] = a
    mu0, cov0 = hmm.means_, hmm.covars_
    quat = slice(3, 7) if layout.orientation else None
    if quat is not None and len(X):
        X[..., quat] = align_hemisphere(X[..., quat], mu0[path][None, :, quat])
    means, covars = mu0.copy(), cov0.copy()
    kappa, nu = s.mean_strength, s.cov_strength
    updated = []
    for state in np.unique(path):
        x = X[:, path == state].reshape(-1, dim)  # every keyframe this state emitted
        n = len(x)
        if n == 0:
            continue
        xbar = x.mean(axis=0)
        dx, d = x - xbar, xbar - mu0[state]
        scatter = dx.T @ dx + (kappa * n / (kappa + n)) * np.outer(d, d)
        means[state] = (kappa * mu0[state] + n * xbar) / (kappa + n)
        covars[state] = (nu * cov0[state] + scatter) / (nu + n)
        updated.append(state)
    if hmm.covariance_type == "diag":
        covars = np.stack([np.diag(np.diag(c)) for c in covars])
    means[updated] = layout.project(means[updated])
    model = GaussianHMM.from_params(
        hmm.startprob_,
        hmm.transmat_,
        hmm.endprob_,
        means,
        covars,
        covariance_type=hmm.covariance_type,
        reg_covar=hmm.reg_covar,
    )
    model.topology = hmm.topology
    return ActionModel(hmm=model, min_path_length=prior.min_path_length, layout=layout)
