"""loopd's generated gRPC stubs (`*_pb2`, `*_pb2_grpc`), written here at build time."""
