"""TensorFlow-datasets builders, one folder per dataset (`import data_pipelines.corl2017`)."""
