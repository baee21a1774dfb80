"""What every splatting backbone shares: the Gaussian store, losses, the backbone contract, the
mixins of the paper (robust mapping, background pruning), PLY export and a conformance kit."""
