"""System configuration, validation and the quick-mode switch.

This is the bottom layer of :mod:`aobook`: every other module imports from here and
nothing here imports another :mod:`aobook` module.

The default :class:`SystemConfig` is the CANARY-like 7x7 SCAO system of Liu et al.
(MNRAS), Table 1, with the choices the paper leaves open filled as Soapy fills them
(see ``DESIGN.md``): 16 phase pixels and 16 detector pixels per subaperture, a 4 arcsec
subaperture field of view, an FFT oversampling of 3 and a zero point of 2e9 photons
s^-1 m^-2 at magnitude 0.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from dataclasses import dataclass

__all__ = [
    "ARCSEC",
    "QUICK",
    "ADDED_FIELDS",
    "PAPER_PRESET",
    "SYSTEMS",
    "SystemConfig",
    "budget",
    "check_positive",
    "check_range",
    "config_hash",
    "run_mode",
    "system_config",
]

#: One arcsecond in radians.
ARCSEC = math.pi / 180.0 / 3600.0

#: Quick mode, read once from the environment variable ``AOBOOK_QUICK`` (``1`` = on).
#: Quick mode cuts sample counts, never the checks.
QUICK = os.environ.get("AOBOOK_QUICK", "0").strip().lower() in {"1", "true", "yes", "on"}


def budget(full, quick):
    """Return ``quick`` in quick mode and ``full`` otherwise.

    Parameters
    ----------
    full, quick : object
        The value for a full run and for a quick (``AOBOOK_QUICK=1``) run.
    """
    return quick if QUICK else full


def run_mode():
    """Return ``"quick"`` or ``"full"``, the mode this process runs in."""
    return "quick" if QUICK else "full"


def check_positive(name, value, unit=""):
    """Raise ``ValueError`` unless ``value`` is a finite number > 0.

    Parameters
    ----------
    name : str
        Parameter name, quoted in the message.
    value : float
        The value to check.
    unit : str, optional
        Unit quoted in the message.
    """
    return check_range(name, value, low=0.0, low_inclusive=False, unit=unit)


def check_range(name, value, low=-math.inf, high=math.inf, low_inclusive=True,
                high_inclusive=True, unit=""):
    """Raise ``ValueError`` unless ``value`` is a finite number inside the range.

    Parameters
    ----------
    name : str
        Parameter name, quoted in the message.
    value : float
        The value to check.
    low, high : float
        Range limits.
    low_inclusive, high_inclusive : bool
        Whether each limit is allowed.
    unit : str, optional
        Unit quoted in the message.

    Returns
    -------
    float
        ``value`` as a float.
    """
    lo = "[" if low_inclusive and math.isfinite(low) else "("
    hi = "]" if high_inclusive and math.isfinite(high) else ")"
    allowed = f"{lo}{low:g}, {high:g}{hi}" + (f" {unit}" if unit else "")
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} is not a number; allowed range is {allowed}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} = {value!r} is not finite; allowed range is {allowed}")
    below = x < low or (x == low and not low_inclusive)
    above = x > high or (x == high and not high_inclusive)
    if below or above:
        raise ValueError(f"{name} = {value!r} is outside the allowed range {allowed}")
    return x


def _check_int(name, value, low, high=10**9):
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} = {value!r} must be an integer in [{low}, {high}]")
    if not low <= value <= high:
        raise ValueError(f"{name} = {value!r} is outside the allowed range [{low}, {high}]")


#: The values of :attr:`SystemConfig.photometry`.
PHOTOMETRY = ("subaperture", "soapy")
#: The values of :attr:`SystemConfig.dm_influence`.
DM_INFLUENCE = ("gaussian", "soapy-piezo")


def _check_choice(name, value, allowed):
    if value not in allowed:
        raise ValueError(f"{name} = {value!r} is not allowed; allowed: " + ", ".join(repr(a) for a in allowed))


@dataclass(frozen=True)
class SystemConfig:
    """The simulated open-loop SCAO system (telescope, Shack-Hartmann WFS, DM, timing).

    Parameters
    ----------
    telescope_diameter : float
        Telescope diameter D in m (4.2).
    central_obscuration : float
        Diameter of the central obscuration in m (1.2).
    n_subaps_across : int
        Subapertures across the pupil (7).
    n_pix_subap : int
        Phase pixels across one subaperture (16), so the pupil grid has
        ``n_subaps_across * n_pix_subap`` pixels across (112, 3.75 cm each).
    n_det_pix : int
        Detector pixels across one subaperture (16).
    subap_fov : float
        Subaperture field of view in arcsec (4).
    fft_oversampling : int
        Fine FFT pixels per detector pixel (3); the FFT has
        ``n_det_pix * fft_oversampling`` points across.
    wfs_wavelength : float
        WFS wavelength in m (600e-9).
    frame_rate : float
        Loop frame rate in Hz (150).
    magnitude : float
        Guide-star magnitude (10).
    zero_point : float
        Photons s^-1 m^-2 at magnitude 0 (2e9).
    read_noise : float
        Detector read noise in electrons RMS per pixel (1).
    noise : bool
        ``False`` gives the noise-free WFS (no photon and no read noise).
    threshold : float
        Thresholded centre of gravity: pixels below ``threshold`` times the
        subaperture maximum are set to zero (0.1).
    min_illumination : float
        A subaperture is active when at least this fraction of it is illuminated (0.5).
    n_actuators_across : int
        Piezo DM actuators across (8), in Fried geometry on the subaperture corners.
    dm_coupling : float
        Inter-actuator coupling: the influence function's value at the neighbouring
        actuator (0.3), for the Gaussian influence function.
    svd_conditioning : float
        Singular values below this fraction of the largest are dropped from the
        control matrix (0.05).
    calibration_poke : float
        Push-pull poke amplitude of the interaction matrix, in rad at 500 nm at the
        actuator (20). It moves the spots by about one detector pixel: the diffraction-
        limited spot (lambda/d = 0.21 arcsec on 0.245 arcsec pixels) is undersampled,
        so the TCoG over-responds to sub-pixel shifts (by 36% for a 1 rad poke), while
        turbulence-broadened spots respond with the geometric gain that a pixel-sized
        poke calibrates (within 6%).
    keep_negative_pixels : bool
        With ``threshold = 0``, whether the centre of gravity keeps the pixels that read
        noise makes negative (True) or zeroes them with every pixel below
        ``threshold`` times the maximum (False, the default). Soapy 0.15 centroids with
        aotools' ``centre_of_gravity``, which applies no threshold at all when it is 0:
        its plain centre of gravity keeps them. Zeroing them leaves a positive
        background (0.4 e- per pixel for 1 e- of read noise, about 100 e- over 256
        pixels, against 480 photons at magnitude 10) that pulls the centroid towards the
        subaperture centre and lowers the slope gain at faint magnitudes (the variant
        "preset, negative pixels zeroed" of ``python -m aobook.presets``). No effect when
        ``threshold > 0`` (negative pixels are below the cut anyway) or without noise.
    photometry : {"subaperture", "soapy"}
        How the guide star's photons are shared among the subapertures.
        ``"subaperture"`` (default): a subaperture receives ``photons_per_subap`` times
        its illuminated fraction (DESIGN.md). ``"soapy"``: as Soapy 0.15's
        ``ShackHartmann.readDetectorPlane``, the photons of the whole pupil,
        ``zero_point * pi/4 (D^2 - D_obs^2) * 10^(-magnitude/2.5) / frame_rate``, are
        shared by the active subapertures in proportion to the square of their
        illuminated fraction (Soapy masks each subaperture's field with the pupil and
        then weights its image by ``subapFillFactor``, both that fraction): 563 photons
        per frame in a fully illuminated subaperture at magnitude 10 instead of 480, and
        166 instead of 252 in the four beside the central obscuration.
    dm_influence : {"gaussian", "soapy-piezo"}
        DM influence functions. ``"gaussian"`` (default): Gaussians of coupling
        ``dm_coupling`` on the subaperture corners (:mod:`aobook.dm`). ``"soapy-piezo"``:
        Soapy's ``Piezo`` DM: a grid of ``n_actuators_across + 2`` nodes (one pitch of
        padding on each side) with the poked actuator at 1, interpolated to the pupil
        plus the padding by a quadratic spline (``RectBivariateSpline``, Soapy's default
        ``interpOrder`` of 2) and its mean removed; it is 0 at the neighbouring
        actuators and has negative side lobes. ``dm_coupling`` is not used.
    """

    telescope_diameter: float = 4.2
    central_obscuration: float = 1.2
    n_subaps_across: int = 7
    n_pix_subap: int = 16
    n_det_pix: int = 16
    subap_fov: float = 4.0
    fft_oversampling: int = 3
    wfs_wavelength: float = 600e-9
    frame_rate: float = 150.0
    magnitude: float = 10.0
    zero_point: float = 2e9
    read_noise: float = 1.0
    noise: bool = True
    threshold: float = 0.1
    min_illumination: float = 0.5
    n_actuators_across: int = 8
    dm_coupling: float = 0.3
    svd_conditioning: float = 0.05
    calibration_poke: float = 20.0
    keep_negative_pixels: bool = False
    photometry: str = "subaperture"
    dm_influence: str = "gaussian"

    def __post_init__(self):
        check_positive("telescope_diameter", self.telescope_diameter, "m")
        check_range("central_obscuration", self.central_obscuration, 0.0, self.telescope_diameter,
                    high_inclusive=False, unit="m")
        _check_int("n_subaps_across", self.n_subaps_across, 1, 256)
        _check_int("n_pix_subap", self.n_pix_subap, 2, 256)
        _check_int("n_det_pix", self.n_det_pix, 2, 256)
        _check_int("fft_oversampling", self.fft_oversampling, 1, 16)
        check_positive("subap_fov", self.subap_fov, "arcsec")
        check_range("wfs_wavelength", self.wfs_wavelength, 1e-7, 2e-5, unit="m")
        check_positive("frame_rate", self.frame_rate, "Hz")
        check_range("magnitude", self.magnitude, -5.0, 30.0)
        check_positive("zero_point", self.zero_point, "photons s^-1 m^-2")
        check_range("read_noise", self.read_noise, 0.0, 1e3, unit="e- RMS")
        if not isinstance(self.noise, bool):
            raise ValueError(f"noise = {self.noise!r} must be True or False")
        check_range("threshold", self.threshold, 0.0, 1.0, high_inclusive=False)
        check_range("min_illumination", self.min_illumination, 0.0, 1.0, low_inclusive=False)
        _check_int("n_actuators_across", self.n_actuators_across, 2, 256)
        check_range("dm_coupling", self.dm_coupling, 0.0, 1.0, low_inclusive=False,
                    high_inclusive=False)
        check_range("svd_conditioning", self.svd_conditioning, 0.0, 1.0, high_inclusive=False)
        check_positive("calibration_poke", self.calibration_poke, "rad")
        if not isinstance(self.keep_negative_pixels, bool):
            raise ValueError(f"keep_negative_pixels = {self.keep_negative_pixels!r} must be True or False")
        _check_choice("photometry", self.photometry, PHOTOMETRY)
        _check_choice("dm_influence", self.dm_influence, DM_INFLUENCE)
        if self.n_field_samples > self.n_fft:
            raise ValueError(
                f"fft_oversampling = {self.fft_oversampling} is too small: the subaperture field "
                f"needs {self.n_field_samples} samples for a {self.subap_fov} arcsec field of view "
                f"but the FFT has only {self.n_fft} points; allowed: n_det_pix * fft_oversampling "
                f">= {self.n_field_samples}")

    # --- derived geometry -------------------------------------------------------
    @property
    def n_pupil(self):
        """Pupil grid size in phase pixels (112)."""
        return self.n_subaps_across * self.n_pix_subap

    @property
    def pixel_scale(self):
        """Phase-pixel size in m (0.0375)."""
        return self.telescope_diameter / self.n_pupil

    @property
    def subap_diameter(self):
        """Subaperture side d in m (0.6)."""
        return self.telescope_diameter / self.n_subaps_across

    @property
    def n_fft(self):
        """FFT size across one subaperture, in fine pixels (48)."""
        return self.n_det_pix * self.fft_oversampling

    @property
    def n_field_samples(self):
        """Field samples across a subaperture for the FFT to span the field of view.

        As in Soapy, the subaperture field is resampled to ``round(fov * d / lambda)``
        points (19), so that the FFT's periodic field of view is close to ``subap_fov``.
        """
        return max(2, int(round(self.subap_fov * ARCSEC * self.subap_diameter / self.wfs_wavelength)))

    @property
    def det_pixel_scale(self):
        """Detector pixel size in arcsec (0.2449 for the default system).

        It is ``fft_oversampling * lambda / (n_fft * d / n_field_samples)``: close to, not
        exactly, ``subap_fov / n_det_pix`` because the field sampling is an integer.
        """
        fine = self.wfs_wavelength * self.n_field_samples / (self.n_fft * self.subap_diameter)
        return self.fft_oversampling * fine / ARCSEC

    @property
    def photons_per_subap(self):
        """Photons per fully illuminated subaperture per frame.

        ``zero_point * d**2 * 10**(-magnitude / 2.5) / frame_rate`` (480 at magnitude 10).
        """
        return self.zero_point * self.subap_diameter**2 * 10 ** (-self.magnitude / 2.5) / self.frame_rate

    def replace(self, **changes):
        """Return a copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def paper(cls, **changes):
        """The ``paper`` preset: the system as Soapy ran it for Liu et al., by hypothesis.

        The default :class:`SystemConfig` is the paper's Table 1. This preset tests the
        hypothesis that the paper's runs had Soapy's code defaults in force where Table 1
        and Soapy's documentation say otherwise, and Soapy's own conventions where aobook
        has chosen differently:

        - ``threshold = 0`` (Soapy's code default of ``centThreshold``; Table 1 and
          Soapy's documentation say 0.1) with ``keep_negative_pixels = True``, Soapy's
          plain centre of gravity at a threshold of 0;
        - ``photometry = "soapy"`` (Soapy's sharing of the pupil's photons);
        - ``dm_influence = "soapy-piezo"`` (Soapy's ``Piezo`` DM, which the paper's
          "8 x 8 piezo" names: :func:`aobook.dm.soapy_piezo_influence`);
        - ``svd_conditioning = 0.0167``: fitted to the paper's level, not known. The paper
          does not state it, and Soapy's default of 0 keeps the DM's unseen modes (a WFE
          of about 3e4 nm). Any value in (0.0148, 0.0189] keeps the same 56 of the Piezo
          DM's 64 modes (the next singular values down are 0.0148, twice, and up 0.0189,
          0.0325); 0.0167 is the geometric middle of that gap, so the preset does not hang
          on where in it the value falls. Of the gaps, this one brings the paper's four
          figures nearest (each within 4%); the variants "preset, 55 modes", "preset,
          58 modes" and "preset, 59 modes" of ``python -m aobook.presets`` show how much
          the figures hang on the modes.

        Everything else is the default system, the 20 rad calibration poke included.
        ``python -m aobook.presets`` measures each factor, one at a time, on the same
        seeds (``data/results/paper-preset.json``).

        Parameters
        ----------
        **changes
            Fields to change in the preset, e.g. ``magnitude=6.0``.
        """
        return cls(**{**PAPER_PRESET, **changes})

    def to_dict(self):
        """All fields as a JSON-serialisable dictionary.

        The fields added for the ``paper`` preset (:data:`ADDED_FIELDS`) are left out while
        they hold their defaults, so that the default system serialises, and hashes, as it
        did before they existed: training-set caches and stored results are matched on it.
        """
        out = dataclasses.asdict(self)
        for name, default in ADDED_FIELDS.items():
            if out[name] == default:
                del out[name]
        return out


#: Fields added after results were first stored, with the defaults that
#: :meth:`SystemConfig.to_dict` leaves out.
ADDED_FIELDS = {f.name: f.default for f in dataclasses.fields(SystemConfig)
                if f.name in ("keep_negative_pixels", "photometry", "dm_influence")}

#: The fields of :meth:`SystemConfig.paper` that differ from the default system.
PAPER_PRESET = {"threshold": 0.0, "keep_negative_pixels": True, "photometry": "soapy",
                "dm_influence": "soapy-piezo", "svd_conditioning": 0.0167}

#: Named systems: ``--system NAME`` on the command line.
SYSTEMS = {"default": SystemConfig, "paper": SystemConfig.paper}


def system_config(name, **changes):
    """The named system (:data:`SYSTEMS`) with some fields changed.

    Raises
    ------
    ValueError
        For an unknown name, listing the known ones.
    """
    if name not in SYSTEMS:
        raise ValueError(f"system = {name!r} is unknown; allowed: " + ", ".join(repr(n) for n in SYSTEMS))
    return SYSTEMS[name](**changes)


def config_hash(*parts):
    """Short SHA-256 of JSON-serialisable parts (dicts, numbers, strings), order-sensitive.

    Used to key caches and to record which configuration produced a file.
    """
    blob = json.dumps(parts, sort_keys=True, default=_json_default).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def _json_default(obj):
    if isinstance(obj, SystemConfig):
        return obj.to_dict()
    if dataclasses.is_dataclass(obj):
        return dataclasses.asdict(obj)
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"cannot hash {type(obj).__name__}")
