"""What every light-set integrator shares (the render loop over camera samples, delta chains, emission) and the linear and Ward baselines."""
