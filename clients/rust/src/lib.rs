//! Client for the reward-critic service. The gRPC client lands with the service (issue "The gRPC service").
