"""Soapy 0.15.0 side of ``benchmarks/simulator.py`` (runs in ``benchmarks/.venv-soapy``).

It drives Soapy's atmosphere and Shack-Hartmann modules directly (no DM, no
reconstructor, no science camera), in the configuration of aobook's default
``SystemConfig``, and prints one JSON line: the derived configuration, the frames per
second of ``wfs.frame(atmos.moveScrns())`` after a warm-up, and the RMS slope.

Not importable from the main venv (it needs Soapy); ``simulator.py`` launches it as
``benchmarks/.venv-soapy/bin/python benchmarks/soapy_worker.py --frames N``.
"""

import argparse
import json
import os
import sys
import tempfile
import time

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

import numpy as np  # noqa: E402
import yaml  # noqa: E402

import soapy  # noqa: E402
from soapy import atmosphere, confParse, simulation, wfs  # noqa: E402


def soapy_config(args):
    """The Soapy YAML configuration that matches aobook's default SystemConfig."""
    return {
        "simName": None, "pupilSize": args.pupil_size, "nGS": 1, "nDM": 0, "nSci": 0,
        "nIters": args.frames + args.warmup, "loopTime": 1.0 / args.frame_rate,
        "threads": args.threads, "verbosity": 0, "simOversize": 1.02,
        "Atmosphere": {
            "scrnNo": 1, "scrnHeights": [0.0], "scrnStrengths": [1.0], "r0": args.r0,
            "L0": [args.L0], "windDirs": [0.0], "windSpeeds": [args.wind_speed],
            "wholeScrnSize": args.screen_size, "subHarmonics": True, "randomSeed": args.seed,
        },
        "Telescope": {"telDiam": args.diameter, "obsDiam": args.obscuration, "mask": "circle"},
        "WFS": {0: {
            "type": "ShackHartmann", "GSPosition": [0.0, 0.0], "GSHeight": 0,
            "wavelength": args.wavelength, "nxSubaps": args.n_subaps,
            "pxlsPerSubap": args.det_pixels, "subapFOV": args.fov, "fftOversamp": args.fft_oversamp,
            # aobook's spots span exactly the subaperture field of view (19 field samples,
            # a 48-point FFT); Soapy's default (False) doubles both to 38 and 96
            "subapFieldStop": True,
            "GSMag": args.magnitude, "photometric_zp": args.zero_point,
            "photonNoise": True, "eReadNoise": args.read_noise,
            "centMethod": "centre_of_gravity", "centThreshold": args.threshold,
            "subapThreshold": 0.5, "propagationMode": "Geometric",
            "fftwThreads": args.threads, "fftwFlag": "FFTW_MEASURE",
        }},
        "Reconstructor": {"type": "MVM"},
    }


def add_system_arguments(p):
    """The atmosphere and WFS options, with aobook's default SystemConfig as defaults."""
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--pupil-size", type=int, default=112)
    p.add_argument("--diameter", type=float, default=4.2)
    p.add_argument("--obscuration", type=float, default=1.2)
    p.add_argument("--n-subaps", type=int, default=7)
    p.add_argument("--det-pixels", type=int, default=16)
    p.add_argument("--fov", type=float, default=4.0)
    p.add_argument("--fft-oversamp", type=int, default=3)
    p.add_argument("--wavelength", type=float, default=600e-9)
    p.add_argument("--magnitude", type=float, default=10.0)
    p.add_argument("--zero-point", type=float, default=2e9)
    p.add_argument("--read-noise", type=float, default=1.0)
    p.add_argument("--threshold", type=float, default=0.1)
    p.add_argument("--r0", type=float, default=0.16)
    p.add_argument("--L0", type=float, default=25.0)
    p.add_argument("--wind-speed", type=float, default=15.0)
    p.add_argument("--frame-rate", type=float, default=150.0)
    p.add_argument("--screen-size", type=int, default=1024)


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--warmup", type=int, default=20)
    add_system_arguments(p)
    args = p.parse_args()

    with tempfile.NamedTemporaryFile("w", suffix=".yaml", delete=False) as fh:
        yaml.safe_dump(soapy_config(args), fh)
        path = fh.name
    try:
        config = confParse.YAML_Configurator(path)
        config.loadSimParams()
    finally:
        os.unlink(path)
    np.random.seed(args.seed)  # Soapy's detector noise uses numpy's global generator
    t0 = time.perf_counter()
    mask = simulation.make_mask(config)
    atmos = atmosphere.atmos(config)
    sh = wfs.ShackHartmann(config, n_wfs=0, mask=mask)
    setup = time.perf_counter() - t0

    for _ in range(args.warmup):
        sh.frame(atmos.moveScrns())
    slopes = np.empty((args.frames, sh.n_measurements))
    t0, cpu0 = time.perf_counter(), time.process_time()
    for i in range(args.frames):
        slopes[i] = sh.frame(atmos.moveScrns())
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    wc = config.wfss[0]
    pixel_scale = wc.subapFOV / wc.pxlsPerSubap  # arcsec per detector pixel, as Soapy takes it
    photons = shackhartmann_photons(config, mask)
    print(json.dumps({
        "soapy_version": soapy.__version__,
        "fps": args.frames / elapsed,
        "cpu_fps": args.frames / cpu,
        "frames": args.frames,
        "setup_s": setup,
        "slope_rms_arcsec": float(np.std(slopes) * pixel_scale),
        "config": {
            "telescope_diameter_m": config.tel.telDiam,
            "obscuration_m": config.tel.obsDiam,
            "pupil_pixels": config.sim.pupilSize,
            "sim_size": config.sim.simSize,
            "pixel_m": 1.0 / config.sim.pxlScale,
            "subaps_across": wc.nxSubaps,
            "active_subaps": sh.n_subaps,
            "detector_pixels": wc.pxlsPerSubap,
            "subap_fov_arcsec": wc.subapFOV,
            "field_samples": sh.nx_subap_interp,
            "fft_size": sh.subapFFTPadding,
            "fft_oversamp": wc.fftOversamp,
            "wavelength_m": wc.wavelength,
            "magnitude": wc.GSMag,
            "photons_per_full_subap": photons,
            "photon_noise": bool(wc.photonNoise),
            "read_noise_e": wc.eReadNoise,
            "centroider": f"{wc.centMethod}, threshold {wc.centThreshold}",
            "r0_m": config.atmos.r0,
            "L0_m": float(config.atmos.L0[0]),
            "wind_m_per_s": float(config.atmos.windSpeeds[0]),
            "frame_rate_hz": 1.0 / config.sim.loopTime,
            "layers": config.atmos.scrnNo,
            "screen": f"{config.atmos.wholeScrnSize}^2 px, translated with RectBivariateSpline",
            "threads": config.sim.threads,
            "numba_threads": os.environ.get("NUMBA_NUM_THREADS", "default"),
        },
    }))


def shackhartmann_photons(config, mask):
    """Photons per fully illuminated subaperture per frame, as Soapy normalises them."""
    wc = config.wfss[0]
    total = wfs.shackhartmann.photons_per_mag(wc.GSMag, mask, 1.0 / config.sim.pxlScale,
                                              wc.exposureTime, wc.photometric_zp)
    d = config.tel.telDiam / wc.nxSubaps
    return float(total / (mask.sum() / config.sim.pxlScale**2) * d * d)


if __name__ == "__main__":
    sys.exit(main())
