"""Build hook: generate the gRPC stubs from the repository's ``proto/`` with grpc_tools.

Why here and not committed: the protocol lives in ``proto/concerto/v1`` and changes with the
learner; generating at build time means an installed client always speaks the protocol of the
tree it was built from. ``grpc_tools.protoc`` is the protoc compiler as a Python module, so no
``protoc`` binary is needed.

grpc's generated code imports its siblings by absolute path (``from concerto.v1 import
experiment_pb2``). Rather than installing a top-level ``concerto`` package (which could collide
with anything else named so) or editing ``sys.path`` at import time, the hook rewrites those
imports to ``concerto_bench._generated.concerto.v1`` right after generation.

Where the .proto files are found, first match wins:
1. ``$CONCERTO_PROTO_DIR`` (a directory holding ``concerto/v1/*.proto``);
2. ``../../proto`` (building from the repository: ``pip install ./clients/python``);
3. ``./proto`` (an sdist, into which :class:`SdistWithProto` copies them).
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.command.sdist import sdist

HERE = Path(__file__).resolve().parent
PROTO_FILES = ("concerto/v1/experiment.proto", "concerto/v1/learner.proto", "concerto/v1/policy.proto")
GENERATED_PACKAGE = "concerto_bench._generated"
_IMPORT = re.compile(r"^(\s*)from concerto\.v1 import ", re.MULTILINE)


def proto_root() -> Path:
    """The directory holding ``concerto/v1/*.proto`` (see the module docstring)."""
    candidates = []
    env = os.environ.get("CONCERTO_PROTO_DIR")
    if env:
        candidates.append(Path(env))
    candidates += [HERE.parent.parent / "proto", HERE / "proto"]
    for c in candidates:
        if all((c / f).is_file() for f in PROTO_FILES):
            return c
    raise RuntimeError(
        "cannot find the concerto .proto files (looked in "
        + ", ".join(str(c) for c in candidates)
        + "); build from the repository (pip install ./clients/python) or set CONCERTO_PROTO_DIR"
    )


def generate(out: Path) -> None:
    """Compile the protos into ``out/concerto_bench/_generated`` and fix their imports."""
    from grpc_tools import protoc  # a build requirement (pyproject.toml)

    import importlib.resources

    root = proto_root()
    dest = out / "concerto_bench" / "_generated"
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    well_known = str(importlib.resources.files("grpc_tools") / "_proto")
    args = [
        "grpc_tools.protoc",
        f"-I{root}",
        f"-I{well_known}",
        f"--python_out={dest}",
        f"--pyi_out={dest}",
        f"--grpc_python_out={dest}",
        *(str(root / f) for f in PROTO_FILES),
    ]
    if protoc.main(args) != 0:
        raise RuntimeError(f"grpc_tools.protoc failed on {root}: {' '.join(args[1:])}")
    for d in (dest, dest / "concerto", dest / "concerto" / "v1"):
        (d / "__init__.py").touch()
    for f in sorted((dest / "concerto" / "v1").iterdir()):
        if f.suffix in (".py", ".pyi"):
            text = f.read_text()
            f.write_text(_IMPORT.sub(rf"\1from {GENERATED_PACKAGE}.concerto.v1 import ", text))


class BuildPyWithProto(build_py):
    """``build_py`` that also generates the stubs (into the build tree, or the source tree when
    installing in editable mode, so that ``pip install -e`` works the same)."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            generate(HERE / "src")
        else:
            generate(Path(self.build_lib))


class SdistWithProto(sdist):
    """An sdist carries a copy of the protos (``./proto``), so a wheel builds from it alone."""

    def make_release_tree(self, base_dir: str, files: list) -> None:
        super().make_release_tree(base_dir, files)
        root = proto_root()
        for f in PROTO_FILES:
            target = Path(base_dir) / "proto" / f
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(root / f, target)


setup(cmdclass={"build_py": BuildPyWithProto, "sdist": SdistWithProto})
