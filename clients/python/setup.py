"""Generates loopd's gRPC stubs from the repository's proto/ into the build (grpcio-tools), so
that `pip install clients/python` from a checkout gives `loopd.v1.*_pb2` matching the server."""

import pathlib

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = pathlib.Path(__file__).resolve().parent
PROTO = HERE.parent.parent / "proto"


class BuildWithStubs(build_py):
    def run(self):
        super().run()
        from grpc_tools import protoc
        import grpc_tools

        protos = sorted(str(p.relative_to(PROTO)) for p in PROTO.glob("loopd/v1/*.proto"))
        if not protos:
            raise SystemExit(f"no .proto files under {PROTO}: install from a loopd checkout")
        out = pathlib.Path(self.build_lib)
        include = pathlib.Path(grpc_tools.__file__).parent / "_proto"
        args = ["protoc", f"-I{PROTO}", f"-I{include}", f"--python_out={out}",
                f"--grpc_python_out={out}", f"--pyi_out={out}", *protos]
        if protoc.main(args) != 0:
            raise SystemExit("grpc_tools.protoc failed on " + " ".join(protos))
        (out / "loopd" / "v1" / "__init__.py").touch()


setup(cmdclass={"build_py": BuildWithStubs})
