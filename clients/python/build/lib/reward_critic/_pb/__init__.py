"""Generated gRPC stubs (tools/gen_stubs.py); do not edit."""
