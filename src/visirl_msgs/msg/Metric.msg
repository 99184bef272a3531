# One named scalar, e.g. a loss term or an evaluation figure.

# Metric name, lower_snake_case (e.g. "loss_recon", "success_rate").
string name
# Its value; units are part of the name where they matter (e.g. "error_cm").
float64 value
