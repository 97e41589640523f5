"""What the real-Blender lane needs from the host, shared by its test files."""
import os
import shutil


def why_not_here() -> str | None:
    """Why the lane cannot run on this host (None: it can)."""
    if os.environ.get("RAYCOMPLEX_REALBLENDER", "1") == "0":
        return "RAYCOMPLEX_REALBLENDER=0"
    if os.geteuid() != 0:
        return "the real-Blender lane needs root (debootstrap, unshare, chroot)"
    if not (shutil.which("unshare") and shutil.which("chroot")):
        return "unshare or chroot missing"
    return None
