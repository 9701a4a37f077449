"""Generates reward_critic/_pb/ from the repository's proto/ with grpcio-tools.

    python clients/python/tools/gen_stubs.py            # rewrite the shipped stubs
    python clients/python/tools/gen_stubs.py --check    # exit 1 if they drifted from proto/

The stubs are shipped so that installing the package needs no protoc; the test suite runs
--check so that they cannot drift from proto/.
"""

import argparse
import pathlib
import re
import sys
import tempfile

HERE = pathlib.Path(__file__).resolve().parent
PROTO_DIR = HERE.parents[2] / "proto" / "reward_critic" / "v1"
OUT_DIR = HERE.parent / "reward_critic" / "_pb"
FILES = ("reward_critic_pb2.py", "reward_critic_pb2_grpc.py", "reward_critic_pb2.pyi")


def generate(out: pathlib.Path) -> None:
    from grpc_tools import protoc

    args = ["protoc", f"-I{PROTO_DIR}", f"--python_out={out}", f"--pyi_out={out}", f"--grpc_python_out={out}", "reward_critic.proto"]
    if protoc.main(args) != 0:
        raise SystemExit("protoc failed")
    # grpc's generated module imports its messages as a top-level module; make it package-relative.
    grpc_file = out / "reward_critic_pb2_grpc.py"
    grpc_file.write_text(re.sub(r"^import reward_critic_pb2 as", "from . import reward_critic_pb2 as", grpc_file.read_text(), flags=re.M))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args()
    if not args.check:
        generate(OUT_DIR)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        generate(pathlib.Path(tmp))
        stale = [f for f in FILES if (pathlib.Path(tmp) / f).read_text() != (OUT_DIR / f).read_text()]
    if stale:
        print(f"stale stubs {stale}: run python clients/python/tools/gen_stubs.py", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
