"""The ray-shooting algorithms of the paper (section 4), one module each.

Every module here is imported by discovery, and each registers its :class:`~..accelerator.Accelerator`
subclass in :data:`~..accelerator.ALGORITHMS`: adding an algorithm is adding a file.
"""
import importlib
import pkgutil

for _info in pkgutil.iter_modules(__path__):
    importlib.import_module(f"{__name__}.{_info.name}")
