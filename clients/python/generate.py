"""Generates the client's gRPC stubs from the daemon's proto/ati/v1/ati.proto with grpcio-tools.

    python generate.py          # writes src/ati_client/_proto/
    python generate.py --check  # exits 1 when the committed stubs differ from what proto/ gives

The proto is compiled as ati_client/_proto/ati.proto so that the generated modules import each
other inside the package; the messages keep their package, ati.v1.
"""
import argparse
import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
PROTO = HERE.parents[1] / "proto" / "ati" / "v1" / "ati.proto"
OUT = HERE / "src" / "ati_client" / "_proto"
FILES = ["ati_pb2.py", "ati_pb2.pyi", "ati_pb2_grpc.py"]


def generate(dest: Path) -> None:
    import grpc_tools
    from grpc_tools import protoc

    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "ati_client" / "_proto"
        src.mkdir(parents=True)
        shutil.copy(PROTO, src / "ati.proto")
        include = Path(grpc_tools.__file__).parent / "_proto"
        args = ["protoc", f"-I{tmp}", f"-I{include}", f"--python_out={tmp}", f"--pyi_out={tmp}", f"--grpc_python_out={tmp}", "ati_client/_proto/ati.proto"]
        if protoc.main(args) != 0:
            sys.exit("protoc failed")
        dest.mkdir(parents=True, exist_ok=True)
        for f in FILES:
            shutil.copy(src / f, dest / f)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--check", action="store_true")
    a = ap.parse_args()
    if not a.check:
        generate(OUT)
        print(f"wrote {', '.join(FILES)} into {OUT}")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        generate(Path(tmp))
        stale = [f for f in FILES if not (OUT / f).is_file() or (OUT / f).read_bytes() != (Path(tmp) / f).read_bytes()]
    if stale:
        print(f"stale stubs in {OUT}: {', '.join(stale)}; run `python clients/python/generate.py`", file=sys.stderr)
        return 1
    print("stubs match proto/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
