"""The physics continuation schedule (problem.continuation): the Python path used by
cio-optimize and the traced path used inside the compiled outer step agree."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cio_jax.cio import problem
from cio_jax.joint import outer


@pytest.mark.parametrize("start,ramp", [(0.01, 150), (0.5, 10), (1.0, 100), (0.01, 0)])
def test_python_and_traced_schedules_agree(start, ramp):
    ks = list(range(0, 200, 7))
    python = np.array([problem.continuation(k, start, ramp) for k in ks])
    traced = jax.jit(jax.vmap(lambda k: jnp.asarray(problem.continuation(k, start, ramp), jnp.float32)))(
        jnp.asarray(ks))
    np.testing.assert_allclose(traced, python, rtol=1e-6)  # float32 rounding
    assert python[0] == pytest.approx(start if ramp > 0 else 1.0)
    assert np.all(np.diff(python) >= 0) and python[-1] == 1.0


def test_outer_config_checks_continuation():
    with pytest.raises(ValueError, match="continuation_start"):
        outer.OuterConfig(continuation_start=0.0).validate()
    with pytest.raises(ValueError, match="continuation_ramp"):
        outer.OuterConfig(continuation_ramp=-1).validate()
