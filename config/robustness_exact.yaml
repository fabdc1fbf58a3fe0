# Model variants for ./eha.sh robustness --variants config/robustness_exact.yaml: the plant AND the model
# the DOB and the controller use change together (model_too: true), so each row is a different actuator
# known exactly; the controller's damping is designed for each (derive_damping), and the PI baseline's
# feed-forward is each model's alpha/(gamma kv sqrt(Ps)). Keys as in config/robustness.yaml.
variants:
  m 0.25 kg: {set: {m: 0.25}, model_too: true}
  m 0.5 kg (paper): {model_too: true}
  m 0.75 kg: {set: {m: 0.75}, model_too: true}
  m 1 kg: {set: {m: 1.0}, model_too: true}
  m 2 kg: {set: {m: 2.0}, model_too: true}
  alpha x0.7: {scale: {alpha: 0.7}, model_too: true}
  alpha x1.3: {scale: {alpha: 1.3}, model_too: true}
