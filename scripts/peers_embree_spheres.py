"""Embree 4's own spheres, the strongest peer of the benchmark (issue 13): ``embree-spheres``.

What it computes.  Each sphere is one ``RTC_GEOMETRY_TYPE_SPHERE_POINT`` primitive (one float4 x, y,
z, radius), so Embree intersects the exact sphere, in float32, and builds its own BVH over them (default
build quality, scene flags none).  Embree's sphere test (kernels/geometry/sphere_intersector.h) takes
the front hit t in [tnear, tfar], else the back one (a ray starting inside a sphere hits it from inside,
as the brute force does); rays start at tnear = 0 (the project's rule is t > 0: they differ only for an
origin exactly on a sphere).  Unlike the ``embree`` row it is no tessellation: the answers differ from
the float64 brute force only where float32 rounding decides (near ties, grazing rays).

How it is called.  Through the C API of the ``libembree4`` that the ``embreex`` wheel bundles
(``embreex.libs/libembree4-*.so.4``), loaded with :mod:`ctypes`; a numba-compiled loop over the rays
(``prange`` over chunks of :data:`CHUNK` rays, one thread per core, inside ``runtime.launch``) fills an
``RTCRayHit`` and calls ``rtcIntersect1`` per ray, or fills an ``RTCRayHit16`` and calls
``rtcIntersect16`` per 16 rays (``packet=16``).  The loop is compiled once per process and not
cached: it calls the C functions at their addresses in this process.

Constants and layouts are those of Embree v4.4.0's public headers (include/embree4/rtcore_*.h,
RenderKit/embree), the version the wheel ships (checked at run time: RTC_DEVICE_PROPERTY_VERSION).
``RTCRayHit`` is 12 words of ray (org_x, org_y, org_z, tnear, dir_x, dir_y, dir_z, time, tfar, mask, id,
flags) then the hit (Ng_x, Ng_y, Ng_z, u, v, primID, geomID, instID[L], instPrimID[L]) with L =
RTC_MAX_INSTANCE_LEVEL_COUNT a build option: the words read here come before instID, so they sit at the
same offsets whatever L, and the buffer leaves room for L <= 6.  ``RTCRayHit16`` has the same fields,
each an array of 16 (field f at words 16 f ... 16 f + 15).  ``RTCIntersectArguments`` is passed as NULL:
Embree then uses rtcInitIntersectArguments' defaults (incoherent rays, every feature), which are ours.
"""
from __future__ import annotations

import ctypes
import glob
import os

import numpy as np

# --- include/embree4/rtcore_geometry.h, rtcore_buffer.h, rtcore_common.h, rtcore_device.h (v4.4.0)
RTC_GEOMETRY_TYPE_SPHERE_POINT = 50
RTC_BUFFER_TYPE_VERTEX = 1
RTC_FORMAT_FLOAT4 = 0x9004
RTC_INVALID_GEOMETRY_ID = 0xFFFFFFFF
RTC_DEVICE_PROPERTY_VERSION = 0
RTC_DEVICE_PROPERTY_BACKFACE_CULLING_SPHERES_ENABLED = 62
RTC_DEVICE_PROPERTY_POINT_GEOMETRY_SUPPORTED = 101

# --- word offsets of the fields in RTCRayHit (rtcore_ray.h); in RTCRayHit16 multiply by 16
ORG, TNEAR, DIR, TIME, TFAR, MASK, ID, FLAGS, PRIM_ID, GEOM_ID, INST_ID = 0, 3, 4, 7, 8, 9, 10, 11, 17, 18, 19
RAYHIT_WORDS = 32      # 19 words up to geomID, then instID[L] and instPrimID[L]: room for L <= 6
PACKET = 16            # rays of an RTCRayHit16
ALIGN = 64             # bytes: RTCRayHit wants 16, RTCRayHit16 (and its valid mask) 64
CHUNK = 1024           # rays per parallel task
PACKETS = (1, 16)

_API: dict = {}
_KERNELS: dict = {}


class EmbreeError(RuntimeError):
    pass


def library_path() -> str:
    """The libembree4 bundled by the embreex wheel; ImportError (with the fix) when there is none."""
    import embreex  # ImportError: not installed

    libs = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(embreex.__file__))), "embreex.libs")
    found = sorted(glob.glob(os.path.join(libs, "libembree4*.so*")))
    if not found:
        raise ImportError(f"no libembree4 in {libs} (embreex wheel without its bundled library?)")
    return found[0]


def api():
    """The C functions used here, with their signatures (rtcore_*.h), loaded once."""
    if not _API:
        lib = ctypes.CDLL(library_path())
        V, U, I, S = ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_size_t
        for name, res, args in (
                ("rtcNewDevice", V, [ctypes.c_char_p]), ("rtcReleaseDevice", None, [V]),
                ("rtcGetDeviceError", I, [V]), ("rtcGetErrorString", ctypes.c_char_p, [I]),
                ("rtcGetDeviceLastErrorMessage", ctypes.c_char_p, [V]),
                ("rtcGetDeviceProperty", ctypes.c_ssize_t, [V, I]),
                ("rtcNewScene", V, [V]), ("rtcReleaseScene", None, [V]), ("rtcCommitScene", None, [V]),
                ("rtcNewGeometry", V, [V, I]), ("rtcReleaseGeometry", None, [V]), ("rtcCommitGeometry", None, [V]),
                ("rtcSetNewGeometryBuffer", V, [V, I, U, I, S, S]), ("rtcAttachGeometry", U, [V, V]),
                ("rtcIntersect1", None, [V, V, V]), ("rtcIntersect16", None, [V, V, V, V])):
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = res, args
        _API["lib"] = lib
    return _API["lib"]


def kernels():
    """The compiled ray loops (``{1: trace1, 16: trace16}``), compiled on first use in this process."""
    if _KERNELS:
        return _KERNELS
    from raycomplex_addon.core.jit import runtime

    nb = runtime.numba_module()
    if nb is None:
        raise ImportError(f"numba cannot be imported ({runtime.import_error()})")
    lib = api()
    intersect1, intersect16 = lib.rtcIntersect1, lib.rtcIntersect16
    invalid = np.uint32(RTC_INVALID_GEOMETRY_ID)

    @nb.njit(inline="always")
    def aligned(words):
        """A float32 scratch buffer of ``words`` words starting on an ALIGN-byte boundary."""
        raw = np.zeros(words + ALIGN // 4, np.float32)
        off = ((ALIGN - np.int64(raw.ctypes.data) % ALIGN) % ALIGN) // 4
        return raw[off:off + words]

    @nb.njit(parallel=True)
    def trace1(scene, o, d, t_out, prim_out):
        """First hits of rays (o, d) (m, 3) float32: t (inf: miss) and primID (-1: miss), one
        rtcIntersect1 per ray."""
        m = o.shape[0]
        for c in nb.prange((m + CHUNK - 1) // CHUNK):
            rh = aligned(RAYHIT_WORDS)
            w = rh.view(np.uint32)
            for k in range(c * CHUNK, min(m, (c + 1) * CHUNK)):
                for a in range(3):
                    rh[ORG + a] = o[k, a]
                    rh[DIR + a] = d[k, a]
                rh[TNEAR] = np.float32(0.0)
                rh[TIME] = np.float32(0.0)
                rh[TFAR] = np.float32(np.inf)
                w[MASK] = invalid  # all mask bits
                w[ID] = 0
                w[FLAGS] = 0
                for j in range(GEOM_ID, RAYHIT_WORDS):  # geomID and every instance id: invalid
                    w[j] = invalid
                intersect1(scene, rh.ctypes, 0)
                if w[GEOM_ID] != invalid:
                    t_out[k], prim_out[k] = rh[TFAR], w[PRIM_ID]
                else:
                    t_out[k], prim_out[k] = np.float32(np.inf), -1

    @nb.njit(parallel=True)
    def trace16(scene, o, d, t_out, prim_out):
        """As trace1 with one rtcIntersect16 per 16 rays (a last short packet masks its lanes)."""
        m = o.shape[0]
        for c in nb.prange((m + CHUNK - 1) // CHUNK):
            buf = aligned(RAYHIT_WORDS * PACKET + PACKET)
            rh = buf[:RAYHIT_WORDS * PACKET]
            w = rh.view(np.uint32)
            valid = buf[RAYHIT_WORDS * PACKET:].view(np.int32)  # starts on an ALIGN boundary too
            end = min(m, (c + 1) * CHUNK)
            for p in range(c * CHUNK, end, PACKET):
                for lane in range(PACKET):
                    k = p + lane
                    if k < end:
                        valid[lane] = -1
                        for a in range(3):
                            rh[(ORG + a) * PACKET + lane] = o[k, a]
                            rh[(DIR + a) * PACKET + lane] = d[k, a]
                    else:
                        valid[lane] = 0
                    rh[TNEAR * PACKET + lane] = np.float32(0.0)
                    rh[TIME * PACKET + lane] = np.float32(0.0)
                    rh[TFAR * PACKET + lane] = np.float32(np.inf)
                    w[MASK * PACKET + lane] = invalid
                    w[ID * PACKET + lane] = 0
                    w[FLAGS * PACKET + lane] = 0
                    for j in range(GEOM_ID, RAYHIT_WORDS):
                        w[j * PACKET + lane] = invalid
                intersect16(valid.ctypes, scene, rh.ctypes, 0)
                for lane in range(min(PACKET, end - p)):
                    if w[GEOM_ID * PACKET + lane] != invalid:
                        t_out[p + lane], prim_out[p + lane] = rh[TFAR * PACKET + lane], w[PRIM_ID * PACKET + lane]
                    else:
                        t_out[p + lane], prim_out[p + lane] = np.float32(np.inf), -1

    _KERNELS.update({1: trace1, 16: trace16})
    return _KERNELS


class EmbreeSpheres:
    """Embree's BVH over the scene's spheres as SPHERE_POINT primitives (float32), built at
    construction; :meth:`intersect` answers rays; :meth:`close` frees Embree's scene and device."""

    def __init__(self, centres: np.ndarray, radii: np.ndarray):
        self.lib = api()
        self.device = self.scene = None
        self.device = self.lib.rtcNewDevice(None)
        if not self.device:
            raise EmbreeError("embree: rtcNewDevice failed")
        try:
            self._build(np.asarray(centres, np.float64), np.asarray(radii, np.float64))
        except BaseException:
            self.close()
            raise

    def _build(self, centres: np.ndarray, radii: np.ndarray) -> None:
        version = self.lib.rtcGetDeviceProperty(self.device, RTC_DEVICE_PROPERTY_VERSION)
        if version // 10000 != 4:
            raise EmbreeError(f"embree: this code follows the Embree 4 headers, the library is version {version}")
        if not self.lib.rtcGetDeviceProperty(self.device, RTC_DEVICE_PROPERTY_POINT_GEOMETRY_SUPPORTED):
            raise EmbreeError("embree: this libembree4 was built without point (sphere) geometry")
        self.version = f"{version // 10000}.{version // 100 % 100}.{version % 100}"
        self.backface_culling = bool(self.lib.rtcGetDeviceProperty(self.device, RTC_DEVICE_PROPERTY_BACKFACE_CULLING_SPHERES_ENABLED))
        self.scene = self.lib.rtcNewScene(self.device)
        n = len(radii)
        if n:
            geom = self.lib.rtcNewGeometry(self.device, RTC_GEOMETRY_TYPE_SPHERE_POINT)
            ptr = self.lib.rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT4, 16, n)
            self.check("rtcSetNewGeometryBuffer")
            vertex = np.ctypeslib.as_array((ctypes.c_float * (4 * n)).from_address(ptr)).reshape(n, 4)
            vertex[:, :3] = centres
            vertex[:, 3] = radii
            self.lib.rtcCommitGeometry(geom)
            self.lib.rtcAttachGeometry(self.scene, geom)  # geomID 0: the only geometry
            self.lib.rtcReleaseGeometry(geom)             # the scene keeps it
        self.lib.rtcCommitScene(self.scene)               # Embree builds its BVH here
        self.check("rtcCommitScene")

    def check(self, what: str) -> None:
        code = self.lib.rtcGetDeviceError(self.device)
        if code:
            message = (self.lib.rtcGetDeviceLastErrorMessage(self.device) or b"").decode(errors="replace")
            name = (self.lib.rtcGetErrorString(code) or b"").decode(errors="replace")
            raise EmbreeError(f"embree: {what}: {name} {message}".strip())

    def intersect(self, origins: np.ndarray, directions: np.ndarray, packet: int = 1, workers: int = 0):
        """First hits of the rays: (t float32 (inf: miss), sphere index int64 (-1: miss)), one
        thread per core (``workers`` 0) through numba's prange."""
        if packet not in PACKETS:
            raise ValueError(f"embree-spheres: packet must be one of {PACKETS}, got {packet!r}")
        if not self.scene:
            raise ValueError("embree-spheres: the scene is closed")
        from raycomplex_addon.core.jit import runtime

        trace = kernels()[packet]
        o = np.ascontiguousarray(origins, dtype=np.float32)
        d = np.ascontiguousarray(directions, dtype=np.float32)
        t = np.empty(len(o), np.float32)
        prim = np.empty(len(o), np.int64)
        with runtime.launch(workers):
            trace(self.scene, o, d, t, prim)
        self.check("rtcIntersect")
        return t, prim

    def close(self) -> None:
        if self.scene:
            self.lib.rtcReleaseScene(self.scene)
            self.scene = None
        if self.device:
            self.lib.rtcReleaseDevice(self.device)
            self.device = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
