"""Opening, copying and exporting USD layers with USD's diagnostics kept off the terminal.

usd-core reports problems two ways: errors become :class:`pxr.Tf.ErrorException` with a
multi-line message, warnings (missing sublayers, unresolved references) go to stderr. Everything
here runs inside a :class:`pxr.Tf.DiagnosticTrap` and turns what it caught into a one-line
:class:`hoconv.errors.InputError` naming the file.
"""
from __future__ import annotations

import contextlib
import itertools
import os
import re
import shutil
import tempfile
import uuid
from pathlib import Path

from pxr import Sdf, Tf, Usd, UsdUtils

from hoconv.errors import InputError

READ_EXTENSIONS = (".usd", ".usda", ".usdc", ".usdz")
_counter = itertools.count()

_NS = re.compile(r"pxrInternal_v\d+_\d+(?:_\d+)*__pxrReserved__::")


def clean_message(text: str, path: os.PathLike | str | None = None) -> str:
    """The first useful message of a USD error text, on one line, without C++ namespaces,
    source locations or the file's own path (the caller names the file)."""
    text = str(text)
    chunks = [c for c in re.split(r"(?:^|\n)\s*Error in '", text) if c.strip()]
    msgs = []
    for c in chunks:
        m = re.match(r"[^']*' at line \d+ in file \S+ : '(.*)'\s*$", c, re.S)
        msgs.append(m.group(1) if m else c)
    msg = msgs[0] if msgs else "unknown USD error"
    msg = _NS.sub("", msg).replace("Sdf_TextFileFormatParser::", "")
    if path is not None:
        for p in sorted({str(path), os.path.abspath(str(path))}, key=len, reverse=True):
            msg = (msg.replace(f"{p}:", "line ").replace(f"<{p}>", "the file")
                   .replace(f"@{p}@<", "this file at <").replace(f"@{p}@", "this file"))
    msg = re.sub(r"\s*\(instantiating stage on stage @[^@]*@ <0x[0-9a-f]+>\)", "", msg)
    return " ".join(msg.split())


@contextlib.contextmanager
def quiet(path=None, *, strict: bool = True, what: str = "not a readable USD layer"):
    """Run USD calls with diagnostics captured. ``Tf.ErrorException`` and (with ``strict``)
    captured errors become :class:`InputError` ("<path>: <what>: <USD's message>"); warnings are
    swallowed (the caller decides)."""
    with Tf.DiagnosticTrap() as trap:
        try:
            try:
                yield trap
            except Tf.ErrorException as e:
                raise InputError(f"{what}: {clean_message(e, path)}", path) from None
            if strict and trap.HasErrors():
                errs = trap.GetErrors()
                raise InputError(f"USD error: {clean_message(errs[0].commentary, path)}", path)
        finally:
            trap.Clear()


def open_stage(path: Path) -> Usd.Stage:
    """Open the stage at ``path`` (a fresh read of the file) or raise a one-line InputError.

    Composition errors (a missing sublayer, reference or payload) are input errors too: sampling a
    half-composed stage would give silently wrong transforms."""
    path = Path(path)
    ident = str(path.resolve())
    with quiet(path):
        if not path.is_file():
            raise InputError("no such file", path)
        if path.stat().st_size == 0:
            raise InputError("not a readable USD layer: the file is empty", path)
        cached = Sdf.Layer.Find(ident)
        if cached is not None and not cached.dirty:
            cached.Reload()
        layer = Sdf.Layer.FindOrOpen(ident)
        if layer is None:
            raise InputError("not a readable USD layer", path)
        stage = Usd.Stage.Open(layer, Usd.Stage.LoadAll)
        if stage is None:
            raise InputError("not a readable USD stage", path)
        errors = stage.GetCompositionErrors()
        if errors:
            more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
            raise InputError(f"composition error: {clean_message(str(errors[0]), path)}{more}", path)
    return stage


def private_copy(stage: Usd.Stage, anchor: Path | None) -> Usd.Stage:
    """A new stage whose root layer is an in-memory copy of ``stage``'s root layer, identified
    next to ``anchor`` (never saved there) so relative asset paths resolve as in the original."""
    src = stage.GetRootLayer()
    fmt = Sdf.FileFormat.FindById("usda")
    with quiet(anchor, what="USD could not copy the stage"):
        if anchor is None or src.anonymous or "[" in src.identifier or src.identifier.lower().endswith(".usdz"):
            layer = Sdf.Layer.CreateAnonymous(".usda")
        else:
            ident = anchor.resolve().parent / f".hoconv-{uuid.uuid4().hex[:12]}-{next(_counter)}.usda"
            layer = Sdf.Layer.New(fmt, str(ident))
        layer.TransferContent(src)
        new = Usd.Stage.Open(layer, Usd.Stage.LoadAll)
    new.SetEditTarget(new.GetRootLayer())
    return new


def _rebase_asset_paths(layer: Sdf.Layer, src_dir: Path, dst_dir: Path):
    """Rewrite relative asset paths of ``layer`` (authored against ``src_dir``) so they resolve
    from ``dst_dir``. Paths that do not name an existing file there are left as written."""
    if src_dir.resolve() == dst_dir.resolve():
        return

    def fix(p: str) -> str:
        if not p or os.path.isabs(p) or "://" in p or "[" in p or "<UDIM>" in p:
            return p
        target = (src_dir / p).resolve()
        if not target.exists():
            return p
        rel = os.path.relpath(target, dst_dir.resolve())
        rel = rel.replace(os.sep, "/")
        return rel if rel.startswith("..") or not p.startswith("./") else "./" + rel

    UsdUtils.ModifyAssetPaths(layer, fix)


def export(stage: Usd.Stage, out: Path, source_dir: Path | None, *, usdz_root_name: str = "root"):
    """Write the root layer of ``stage`` to ``out`` in the format of its extension."""
    out = Path(out)
    ext = out.suffix.lower()
    root = stage.GetRootLayer()
    with quiet(out, what="USD could not write the file"):
        layer = root
        if source_dir is not None and source_dir.resolve() != out.resolve().parent:
            layer = Sdf.Layer.CreateAnonymous(".usda")
            layer.TransferContent(root)
            _rebase_asset_paths(layer, source_dir, out.resolve().parent)
        if ext == ".usdz":
            tmpdir = Path(tempfile.mkdtemp(prefix=".hoconv-usdz-", dir=out.resolve().parent))
            try:
                inner = tmpdir / f"{usdz_root_name}.usdc"
                if source_dir is not None:
                    staged = Sdf.Layer.CreateAnonymous(".usdc")
                    staged.TransferContent(layer)
                    _rebase_asset_paths(staged, out.resolve().parent, tmpdir)
                    layer = staged
                if not layer.Export(str(inner)):
                    raise InputError("USD could not write the package's root layer", out)
                if not UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(inner)), str(out)):
                    raise InputError("USD could not write the .usdz package", out)
            finally:
                shutil.rmtree(tmpdir, ignore_errors=True)
        else:
            if not layer.Export(str(out)):
                raise InputError("USD could not write the file", out)
        verify(out)


def verify(out: Path):
    """Read the written file back (an anonymous layer, not the registry's): USD can write values
    it cannot read again, and a file hoconv wrote must open."""
    with quiet(out):
        try:
            back = Sdf.Layer.OpenAsAnonymous(str(out))
        except Tf.ErrorException as e:
            raise RuntimeError(f"{out}: the written USD file does not read back: {clean_message(e, out)}") from None
        if back is None:
            raise RuntimeError(f"{out}: the written USD file does not read back")
