"""Piezo deformable mirror: influence functions, interaction and control matrices.

The DM has ``n_actuators_across**2`` actuators (8 x 8) in Fried geometry: actuators sit on
the corners of the subapertures, with a pitch equal to the subaperture size (0.6 m), so
the outer ring lies on the pupil edge. Each influence function is a Gaussian,

``h(r) = exp(ln(c) (r / pitch)^2)``,

with coupling ``c`` (0.3) its value at the neighbouring actuator, and 1 rad of phase at
500 nm at its own actuator per unit command. DM shapes are phase in rad at 500 nm.

With ``config.dm_influence = "soapy-piezo"`` the influence functions are those of Soapy's
``Piezo`` DM instead (:func:`soapy_piezo_influence`), as the ``paper`` preset uses them.
"""

from __future__ import annotations

import numpy as np
import scipy.interpolate

from aobook.wfs import ShackHartmann

__all__ = ["SOAPY_PIEZO_ORDER", "DeformableMirror", "control_matrix", "interaction_matrix",
           "soapy_piezo_influence"]

#: Spline order of Soapy's ``Piezo`` influence functions: ``DmConfig.interpOrder``'s default.
SOAPY_PIEZO_ORDER = 2


def soapy_piezo_influence(config, order=SOAPY_PIEZO_ORDER):
    """Influence functions of Soapy's ``Piezo`` DM on the pupil grid.

    As ``soapy.DM.Piezo.makeIMatShapes``: the DM spans the pupil plus one actuator pitch
    on each side, ``n_dm = n_pupil + 2 round(n_pupil / n_act)`` elements; each
    influence function is a grid of ``(n_act + 2)^2`` nodes, 1 at the poked actuator and
    0 elsewhere, interpolated by ``scipy.interpolate.RectBivariateSpline`` of degree
    ``order`` at ``linspace(0, n_act + 1, n_dm)`` along each axis, with its mean over the
    ``n_dm x n_dm`` elements removed, and cut to the pupil. The actuators sit
    ``(n_dm - 1) / (n_act + 1)`` elements apart (15.4 pixels, 0.579 m, for the default
    grid), the outer ones 1.9 pixels inside the pupil edge. An interpolating spline is 0
    at the neighbouring actuators and has negative side lobes, unlike the Gaussian.
    ``tests/test_dm_loop.py`` checks the functions against Soapy 0.15.0's own where its
    virtual environment is installed (``benchmarks/requirements-soapy.txt``).

    Parameters
    ----------
    config : aobook.config.SystemConfig
        Gives the pupil grid and ``n_actuators_across``.
    order : int
        Spline degree (Soapy's ``interpOrder``, 2 by default; 1 to 5).

    Returns
    -------
    influence : numpy.ndarray of float32, shape (n_act**2, n_pupil, n_pupil)
        Phase (rad at 500 nm) per unit command; actuator ``iy * n_act + ix``.
    positions : numpy.ndarray, shape (n_act**2, 2)
        (x, y) of each actuator in m from the pupil centre.
    """
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= order <= 5:
        raise ValueError(f"order = {order!r} must be an integer spline degree in [1, 5]")
    n_act, n = config.n_actuators_across, config.n_pupil
    pad = int(round(n / n_act))  # Soapy's round(spcing), spcing = nx_dm_elements / nxActuators
    n_dm = n + 2 * pad
    coords = np.linspace(0, n_act + 1, n_dm)  # node coordinate of each DM element
    nodes = np.arange(n_act + 2)
    influence = np.empty((n_act * n_act, n, n), np.float32)
    for iy in range(n_act):
        for ix in range(n_act):
            grid = np.zeros((n_act + 2, n_act + 2))
            grid[iy + 1, ix + 1] = 1.0
            shape = scipy.interpolate.RectBivariateSpline(nodes, nodes, grid, kx=order, ky=order)(coords, coords)
            shape -= shape.mean()
            influence[iy * n_act + ix] = shape[pad:pad + n, pad:pad + n]
    pupil_pixel = (np.arange(1, n_act + 1) * (n_dm - 1) / (n_act + 1)) - pad  # actuator k on the pupil grid
    xy = (pupil_pixel + 0.5) * config.pixel_scale - config.telescope_diameter / 2
    ax, ay = np.meshgrid(xy, xy)
    return influence, np.stack([ax.ravel(), ay.ravel()], axis=1)


class DeformableMirror:
    """A piezo-stack DM with Gaussian (or Soapy ``Piezo``) influence functions.

    Parameters
    ----------
    config : aobook.config.SystemConfig
        Gives the grid, ``n_actuators_across``, ``dm_influence`` and ``dm_coupling``.

    Attributes
    ----------
    n_actuators : int
        Number of actuators (64).
    actuator_positions : numpy.ndarray, shape (n_actuators, 2)
        (x, y) of each actuator in m from the pupil centre.
    influence : numpy.ndarray, shape (n_actuators, n_pupil, n_pupil), float32
        Phase (rad at 500 nm) of a unit command on each actuator.
    """

    def __init__(self, config):
        self.config = config
        n_act = config.n_actuators_across
        pitch = config.telescope_diameter / (n_act - 1)
        coords = np.arange(n_act) * pitch - config.telescope_diameter / 2
        ax, ay = np.meshgrid(coords, coords)
        self.pitch = pitch
        self.actuator_positions = np.stack([ax.ravel(), ay.ravel()], axis=1)
        self.n_actuators = n_act * n_act
        if config.dm_influence == "soapy-piezo":
            self.influence, self.actuator_positions = soapy_piezo_influence(config)
            self.pitch = float(self.actuator_positions[1, 0] - self.actuator_positions[0, 0])
        else:
            self.influence = self._gaussian_influence(self.actuator_positions)
        self._flat_influence = self.influence.reshape(self.n_actuators, -1)

    def _gaussian_influence(self, positions):
        """Gaussian influence functions (rad per unit command) of actuators at ``positions`` (m), on the pupil grid."""
        config = self.config
        x = (np.arange(config.n_pupil) + 0.5) * config.pixel_scale - config.telescope_diameter / 2
        dx = x[None, :] - positions[:, 0, None]  # (n_act, n)
        dy = x[None, :] - positions[:, 1, None]
        alpha = np.log(config.dm_coupling) / self.pitch**2
        # separable Gaussian along the grid's axes: h = exp(alpha dy^2) exp(alpha dx^2); the
        # Gaussian is isotropic, so a rotated grid of actuators needs no other form
        return (np.exp(alpha * dy**2)[:, :, None] * np.exp(alpha * dx**2)[:, None, :]).astype(np.float32)

    def misregistered(self, gain=1.0, shift=(0.0, 0.0), rotation=0.0):
        """The same DM as the WFS would find it after a model error: the true DM of a closed loop.

        Parameters
        ----------
        gain : float
            Its response relative to the calibrated one (1: as calibrated).
        shift : tuple of float
            Lateral misregistration (x, y) of the actuator grid against the WFS, in
            actuator pitches (one pitch is one subaperture).
        rotation : float
            Rotation of the actuator grid about the pupil centre, in degrees.

        Returns
        -------
        DeformableMirror
            A copy whose ``influence`` holds the moved and scaled influence functions.

        Raises
        ------
        ValueError
            For a non-positive gain, or a moved Soapy ``Piezo`` DM (only the Gaussian
            influence functions are defined off their grid).
        """
        if not float(gain) > 0:
            raise ValueError(f"gain = {gain!r} must be > 0 (the DM's true response relative to its model)")
        moved = tuple(shift) != (0.0, 0.0) or float(rotation) != 0.0
        if moved and self.config.dm_influence != "gaussian":
            raise ValueError(f"a misregistered DM needs dm_influence = 'gaussian'; this one is "
                             f"{self.config.dm_influence!r}")
        other = DeformableMirror.__new__(DeformableMirror)
        other.__dict__.update(self.__dict__)
        influence = self.influence
        if moved:
            angle = np.deg2rad(float(rotation))
            rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
            other.actuator_positions = self.actuator_positions @ rot.T + np.asarray(shift, float) * self.pitch
            influence = self._gaussian_influence(other.actuator_positions)
        other.influence = (influence * np.float32(gain)).astype(np.float32)
        other._flat_influence = other.influence.reshape(self.n_actuators, -1)
        return other

    def surface(self, commands):
        """DM phase for commands of shape (..., n_actuators), in rad at 500 nm.

        Returns
        -------
        numpy.ndarray, shape (..., n_pupil, n_pupil)
        """
        commands = np.asarray(commands, dtype=np.float32)
        n = self.config.n_pupil
        return (commands @ self._flat_influence).reshape(*commands.shape[:-1], n, n)

    def fit(self, phase, mask):
        """Least-squares commands that best fit phase over the pupil (the fitting error).

        Parameters
        ----------
        phase : numpy.ndarray, shape (..., n_pupil, n_pupil)
            Phase in rad at 500 nm.
        mask : numpy.ndarray of bool, shape (n_pupil, n_pupil)
            Pupil pixels to fit.

        Returns
        -------
        numpy.ndarray, shape (..., n_actuators)
        """
        basis = self._flat_influence[:, mask.ravel()].astype(float)
        basis = basis - basis.mean(axis=1, keepdims=True)  # piston is not fitted
        pinv = np.linalg.pinv(basis.T, rcond=1e-6)
        values = np.asarray(phase)[..., mask]
        values = values - values.mean(axis=-1, keepdims=True)
        return values @ pinv.T


def interaction_matrix(wfs, dm, poke=None):
    """Interaction matrix by push-pull pokes through the noise-free WFS.

    Parameters
    ----------
    wfs : aobook.wfs.ShackHartmann
        The WFS; its configuration is used with ``noise=False``.
    dm : DeformableMirror
        The DM.
    poke : float, optional
        Poke amplitude in rad at 500 nm; ``config.calibration_poke`` by default (see
        :class:`aobook.config.SystemConfig` for why it is about one pixel of spot motion).

    Returns
    -------
    numpy.ndarray, shape (n_slopes, n_actuators)
        Slopes (arcsec) per unit command.
    """
    poke = wfs.config.calibration_poke if poke is None else poke
    noise_free = ShackHartmann(wfs.config.replace(noise=False), device=wfs.device,
                               chunk_frames=wfs.chunk_frames)
    surfaces = dm.influence * poke
    push = noise_free.measure(surfaces)
    pull = noise_free.measure(-surfaces)
    return ((push - pull) / (2 * poke)).T.astype(float)


def control_matrix(interaction, conditioning=0.05):
    """Least-squares reconstructor by truncated SVD.

    Singular values below ``conditioning`` times the largest are dropped.

    Parameters
    ----------
    interaction : numpy.ndarray, shape (n_slopes, n_actuators)
        Interaction matrix.
    conditioning : float
        Relative threshold (0.05).

    Returns
    -------
    control : numpy.ndarray, shape (n_actuators, n_slopes)
        Commands per slope (per arcsec).
    n_modes : int
        Number of singular modes kept.
    """
    u, s, vt = np.linalg.svd(interaction, full_matrices=False)
    keep = s >= conditioning * s[0]
    control = (vt[keep].T / s[keep]) @ u[:, keep].T
    return control, int(keep.sum())
