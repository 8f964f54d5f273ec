"""A feed-forward ONNX graph as a JAX ``obs -> action`` function (``--policy onnx:<file>``).

    torch.onnx.export(agent.actor_mean, torch.zeros(1, obs_dim), "policy.onnx", dynamo=False)  # CleanRL's PPO

The graph's first input takes a batch of observations [B, N_s] (or one observation [N_s]); its first
output is the action. Its initializers and ``Constant`` nodes are the weights. Operators:
:data:`OPERATORS`; any other is refused in one line naming it. The file is a protobuf read by the
``onnx`` package: nothing in it runs as code.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np


def _gemm(node, a, b, c=None):
  alpha, beta = node.get("alpha", 1.0), node.get("beta", 1.0)
  a = a.T if node.get("transA", 0) else a
  b = b.T if node.get("transB", 0) else b
  out = alpha * (a @ b)
  return out if c is None else out + beta * c


def _clip(node, x, low=None, high=None):
  low = node.get("min", -jnp.inf) if low is None else low
  high = node.get("max", jnp.inf) if high is None else high
  return jnp.clip(x, low, high)


def _flatten(node, x):
  axis = node.get("axis", 1)
  return x.reshape((int(np.prod(x.shape[:axis])), -1))


OPERATORS: dict[str, Callable] = {
    "Gemm": _gemm,
    "MatMul": lambda node, a, b: a @ b,
    "Add": lambda node, a, b: a + b,
    "Sub": lambda node, a, b: a - b,
    "Mul": lambda node, a, b: a * b,
    "Div": lambda node, a, b: a / b,
    "Neg": lambda node, x: -x,
    "Relu": lambda node, x: jax.nn.relu(x),
    "Tanh": lambda node, x: jnp.tanh(x),
    "Sigmoid": lambda node, x: jax.nn.sigmoid(x),
    "Elu": lambda node, x: jax.nn.elu(x, node.get("alpha", 1.0)),
    "LeakyRelu": lambda node, x: jax.nn.leaky_relu(x, node.get("alpha", 0.01)),
    "Softplus": lambda node, x: jax.nn.softplus(x),
    "Exp": lambda node, x: jnp.exp(x),
    "Sqrt": lambda node, x: jnp.sqrt(x),
    "Clip": _clip,
    "Identity": lambda node, x: x,
    "Flatten": _flatten,
}


class _Attributes(dict):
  def get(self, name, default=None):
    return super().get(name, default)


def _attributes(node) -> _Attributes:
  from onnx import helper

  return _Attributes({attribute.name: helper.get_attribute_value(attribute) for attribute in node.attribute})


def load_onnx(path: str | Path) -> tuple[Callable, dict[str, np.ndarray], dict]:
  """The graph of an ONNX file as ``obs [N_s] -> action [N_a]``, its weights by name, and a description.

  Raises:
    FileNotFoundError: no such file.
    ValueError: not an ONNX model, an operator outside :data:`OPERATORS` (named), or a graph whose
      inputs are not one observation tensor.
  """
  import onnx
  from onnx import numpy_helper

  path = Path(path)
  if not path.is_file():
    raise FileNotFoundError(f"ONNX model not found: {path}")
  try:
    model = onnx.load(str(path))
  except Exception as error:  # noqa: BLE001 (protobuf's decode errors)
    raise ValueError(f"{path} is not an ONNX model ({type(error).__name__})") from None
  graph = model.graph
  weights = {tensor.name: numpy_helper.to_array(tensor) for tensor in graph.initializer}
  nodes = []
  for node in graph.node:
    if node.op_type == "Constant":
      weights[node.output[0]] = numpy_helper.to_array(_attributes(node)["value"])
      continue
    if node.op_type not in OPERATORS:
      raise ValueError(f"{path}: ONNX operator {node.op_type} is not supported (supported: {', '.join(OPERATORS)})")
    nodes.append((node.op_type, _attributes(node), tuple(node.input), tuple(node.output)))
  inputs = [value.name for value in graph.input if value.name not in weights]
  if len(inputs) != 1:
    raise ValueError(f"{path}: the graph must take one observation input, it takes {inputs}")
  output = graph.output[0].name
  constants = {name: jnp.asarray(value) for name, value in weights.items()}

  def policy(obs: jax.Array) -> jax.Array:
    values = dict(constants)
    values[inputs[0]] = jnp.asarray(obs, jnp.float32)[None]
    for op_type, attributes, node_inputs, node_outputs in nodes:
      arguments = [values[name] if name else None for name in node_inputs]
      values[node_outputs[0]] = OPERATORS[op_type](attributes, *arguments)
    return values[output].reshape(-1)

  dims = graph.input[[value.name for value in graph.input].index(inputs[0])].type.tensor_type.shape.dim
  description = {"format": "onnx", "operators": sorted({op for op, *_ in nodes}),
                 "observation_size": int(dims[-1].dim_value) if dims and dims[-1].dim_value else None}
  return policy, weights, description
