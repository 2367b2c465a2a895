"""Skills exported for a real-time controller (``ncds-drake export``).

A skill's velocity field — for a latent skill the decoded ẋ(x) the robot follows — is traced
with ``torch.export`` (``graph``: the same weights in a traceable float64 form) and compiled
by AOTInductor into one ``.pt2`` package (``compile``) that C++ loads through libtorch's
``AOTIModelPackageLoader`` and Python through :func:`load_exported`, without ncds-drake.
The package carries its metadata and is written only after it matched the skill
(``parity``, ``package``). Why AOTInductor and not ONNX: ``docs/export.md``.
"""

from ncds_drake.export.package import FORMAT, VERSION, ExportedField, ExportFileError, export_skill, load_exported

__all__ = ["FORMAT", "VERSION", "ExportFileError", "ExportedField", "export_skill", "load_exported"]
