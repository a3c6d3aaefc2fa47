"""Network architectures of the predictors."""
