# Type stubs of the magtrack package (the extension magtrack._core). SI units: m, T, A m^2, s.
import os
from typing import Any, Iterator, Optional, Sequence, Union

import numpy as np
import numpy.typing as npt

__version__: str
scenes: list[str]

StrPath = Union[str, "os.PathLike[str]"]
ArrayLike = npt.ArrayLike

class Error(Exception): ...
class InvalidInputError(Error, ValueError): ...
class UnavailableError(Error, RuntimeError): ...

class SensorArray:
    name: str
    def __init__(
        self,
        positions: ArrayLike,
        orientations: Optional[ArrayLike] = None,
        ids: Optional[Sequence[int]] = None,
        name: str = "",
    ) -> None: ...
    @staticmethod
    def load(path: str) -> SensorArray: ...
    @staticmethod
    def from_json(text: str) -> SensorArray: ...
    @staticmethod
    def paper() -> SensorArray: ...
    def to_json(self) -> str: ...
    def save(self, path: str, *, overwrite: bool = False) -> None: ...
    @property
    def positions(self) -> npt.NDArray[np.float64]: ...  # (K, 3) m
    @property
    def orientations(self) -> npt.NDArray[np.float64]: ...  # (K, 3, 3)
    @property
    def ids(self) -> npt.NDArray[np.int32]: ...
    def index_of(self, id: int) -> int: ...
    def __len__(self) -> int: ...

class Calibration:
    accepted: bool
    reasons: list[str]
    summary: str
    field_magnitude_ut: float
    lsb_per_ut: float
    full_scale_ut: float
    temperature_c: float
    temperature_min_c: float
    temperature_max_c: float
    temperature_compensated: bool
    guidance: list[str]
    readings: int
    device_serial: str
    date: str
    @staticmethod
    def load(path: str) -> Calibration: ...
    @staticmethod
    def from_json(text: str) -> Calibration: ...
    @staticmethod
    def nominal(array: SensorArray, lsb_per_ut: float = 6.6, full_scale_ut: float = 500.0) -> Calibration: ...
    @staticmethod
    def simulated(seed: int = 1, array: Optional[SensorArray] = None) -> Calibration: ...
    def apply(self, counts: ArrayLike, saturated: Optional[ArrayLike] = None) -> npt.NDArray[np.float64]: ...
    def to_json(self) -> str: ...
    def save(self, path: str, *, overwrite: bool = False) -> None: ...
    @property
    def ids(self) -> npt.NDArray[np.int32]: ...
    @property
    def offsets(self) -> npt.NDArray[np.float64]: ...  # (K, 3) counts
    @property
    def T(self) -> npt.NDArray[np.float64]: ...  # (K, 3, 3) T per count
    @property
    def R(self) -> npt.NDArray[np.float64]: ...  # (K, 3, 3)
    @property
    def gains(self) -> npt.NDArray[np.float64]: ...
    @property
    def sigma_offsets_ut(self) -> npt.NDArray[np.float64]: ...  # (K, 3) 1 sigma, uT
    @property
    def sigma_gains(self) -> npt.NDArray[np.float64]: ...  # (K, 3) 1 sigma, relative
    @property
    def sigma_non_orthogonality_deg(self) -> npt.NDArray[np.float64]: ...  # (K, 3)
    @property
    def sigma_rotation_deg(self) -> npt.NDArray[np.float64]: ...  # (K, 3), 0 for sensor 0
    @property
    def gain_drift_per_c(self) -> npt.NDArray[np.float64]: ...  # (K, 3) 1/degC
    @property
    def offset_drift_ut_per_c(self) -> npt.NDArray[np.float64]: ...  # (K, 3) uT/degC
    @property
    def sensor_accepted(self) -> npt.NDArray[np.bool_]: ...
    @property
    def reference_orientation(self) -> npt.NDArray[np.float64]: ...
    def __len__(self) -> int: ...

class Pose:
    seq: int
    time: float
    status: str
    ok: bool
    position: npt.NDArray[np.float64]
    moment: npt.NDArray[np.float64]
    background: npt.NDArray[np.float64]
    sigma_position: npt.NDArray[np.float64]
    sigma_moment: npt.NDArray[np.float64]
    sigma_background: npt.NDArray[np.float64]
    moment_magnitude: float
    residual_rms: float
    chi2_per_dof: float
    iterations: int
    fits: int
    cold_start: bool
    missing: int
    rejected: int
    fit_us: float
    true_position: npt.NDArray[np.float64]
    error: float
    crb: float

class MagnetPose:
    identity: int
    status: str
    ok: bool
    position: npt.NDArray[np.float64]
    moment: npt.NDArray[np.float64]
    sigma_position: npt.NDArray[np.float64]
    moment_magnitude: float
    frames: int
    truth: Optional[int]
    true_position: npt.NDArray[np.float64]
    true_moment: npt.NDArray[np.float64]
    error: float
    crb: float

class MultiPose:
    seq: int
    time: float
    status: str
    ok: bool
    cold_start: bool
    num_magnets: int
    fits: int
    background: npt.NDArray[np.float64]
    residual_rms: float
    chi2_per_dof: float
    fit_us: float
    missing: int
    rejected: int
    magnets: list[MagnetPose]

class Session:
    def __init__(
        self,
        source: Optional[StrPath] = None,
        *,
        simulate: Optional[str] = None,
        frames: Optional[int] = None,
        seed: int = 1,
        noise_ut: float = 0.15,
        rate_hz: float = 100.0,
        corrupt: float = 0.0,
        temperature_c: float = ...,
        array: Union[SensorArray, StrPath, None] = None,
        calibration: Union[Calibration, StrPath, None] = None,
        realtime: bool = False,
        speed: float = 1.0,
        frame_rate_hz: float = 0.0,
        num_sensors: int = 0,
        noise_model_ut: float = 0.0,
        max_chi2_dof: float = 10.0,
        max_duration_s: float = 0.0,
        timing: bool = False,
        busy_poll: bool = False,
        magnets: int = 1,
    ) -> None: ...
    def __enter__(self) -> Session: ...
    def __exit__(self, *args: Any) -> bool: ...
    def __iter__(self) -> Iterator[Union[Pose, MultiPose]]: ...
    def __next__(self) -> Union[Pose, MultiPose]: ...
    def read(self, max_frames: int = 0) -> Union[np.ndarray, list[MultiPose]]: ...
    @property
    def magnets(self) -> int: ...
    def stop(self) -> None: ...
    def close(self) -> None: ...
    @property
    def closed(self) -> bool: ...
    @property
    def end(self) -> Optional[str]: ...
    @property
    def end_message(self) -> str: ...
    @property
    def counters(self) -> dict[str, Any]: ...
    @property
    def array(self) -> SensorArray: ...
    @property
    def array_origin(self) -> str: ...
    @property
    def calibration(self) -> Calibration: ...
    @property
    def calibration_origin(self) -> str: ...
    @property
    def nominal_calibration(self) -> bool: ...
    @property
    def simulated(self) -> bool: ...
    @property
    def temperature(self) -> str: ...
    @property
    def source(self) -> str: ...

def track(
    source: Union[StrPath, ArrayLike, None] = None,
    *,
    simulate: Optional[str] = None,
    array: Union[SensorArray, StrPath, None] = None,
    calibration: Union[Calibration, StrPath, None] = None,
    frames: Optional[int] = None,
    seed: int = 1,
    noise_ut: float = 0.15,
    rate_hz: float = 100.0,
    corrupt: float = 0.0,
    temperature_c: float = ...,
    frame_rate_hz: float = 0.0,
    num_sensors: int = 0,
    noise_model_ut: float = 0.0,
    max_chi2_dof: float = 10.0,
    timing: bool = False,
    valid: Optional[ArrayLike] = None,
    time: Optional[ArrayLike] = None,
    predict_velocity: bool = False,
) -> np.ndarray: ...
def fit(
    array: SensorArray,
    fields: ArrayLike,
    start: Optional[Sequence[ArrayLike]] = None,
    moment: str = "free",
    background: str = "free",
    moment_magnitude: Optional[float] = None,
    background_magnitude: Optional[float] = None,
    background_vector: Optional[ArrayLike] = None,
    noise_ut: float = 0.15,
    valid: Optional[ArrayLike] = None,
    time: Optional[ArrayLike] = None,
    loss: str = "none",
    covariance: bool = True,
) -> np.ndarray: ...
def cramer_rao_bound(
    array: SensorArray,
    position: ArrayLike,
    moment: ArrayLike,
    background: Optional[ArrayLike] = None,
    noise_ut: float = 0.15,
    moment_model: str = "free",
    background_model: str = "free",
    valid: Optional[ArrayLike] = None,
) -> dict[str, Any]: ...
def calibrate(
    counts: ArrayLike,
    field_ut: Optional[float] = None,
    array: Optional[SensorArray] = None,
    ids: Optional[Sequence[int]] = None,
    lsb_per_ut: float = 6.6,
    full_scale_ut: float = 500.0,
    temperature_c: float = ...,
    residual: str = "algebraic",
    loss: str = "none",
) -> Calibration: ...
def simulate_calibration(
    readings: int = 2000, seed: int = 1, array: Optional[SensorArray] = None, temperature_c: float = 25.0
) -> dict[str, Any]: ...

class Simulation:
    counts: npt.NDArray[np.int16]
    saturated: npt.NDArray[np.bool_]
    fields: npt.NDArray[np.float64]
    true_field: npt.NDArray[np.float64]
    position: npt.NDArray[np.float64]
    moment: npt.NDArray[np.float64]
    background: npt.NDArray[np.float64]
    time: npt.NDArray[np.float64]
    seq: npt.NDArray[np.uint64]
    wire: Optional[bytes]
    array: SensorArray
    calibration: Calibration
    scene: str
    def __len__(self) -> int: ...

def simulate(
    scene: str = "circle",
    frames: int = 1000,
    seed: int = 1,
    noise_ut: float = 0.15,
    rate_hz: float = 100.0,
    array: Optional[SensorArray] = None,
    temperature_c: float = ...,
    wire: bool = True,
) -> Simulation: ...

class Frames:
    seq: npt.NDArray[np.uint64]
    wire_seq: npt.NDArray[np.uint16]
    time: npt.NDArray[np.float64]
    receive_time_ns: npt.NDArray[np.uint64]
    counts: npt.NDArray[np.int16]
    sensor_map: int
    num_sensors: int
    counters: dict[str, int]
    def __len__(self) -> int: ...

def decode(data: bytes, sensors: int = 0, aligned: bool = False) -> Frames: ...
def encode(counts: ArrayLike, seq: Optional[Sequence[int]] = None) -> bytes: ...

class Recording:
    def __init__(self, path: str) -> None: ...
    @property
    def metadata(self) -> dict[str, Any]: ...
    @property
    def array(self) -> Optional[SensorArray]: ...
    @property
    def calibration(self) -> Optional[Calibration]: ...
    @property
    def path(self) -> str: ...
    @property
    def stats(self) -> str: ...
    def frames(self, num_sensors: int = 0, frame_rate_hz: float = 0.0) -> Frames: ...
    @staticmethod
    def write(
        path: str,
        data: Union[bytes, Sequence[bytes]],
        *,
        times_ns: Optional[Sequence[int]] = None,
        array: Optional[SensorArray] = None,
        calibration: Optional[Calibration] = None,
        device_id: str = "",
        note: str = "",
        starts_at_frame: bool = True,
        rate_hz: float = 100.0,
        overwrite: bool = False,
    ) -> None: ...
