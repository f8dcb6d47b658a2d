"""The gRPC contract: ``igsf.proto`` and its generated stubs (``igsf_pb2``,
``igsf_pb2_grpc``; regenerate with ``make proto``). They need protobuf and grpcio (the
``serve`` extra), so nothing imports them but the gRPC server and client."""
