"""The numpy science: quadrature, the homogenized energy model, convergence, the inverse, the control
laws, the plant options, the references and the two simulation schemes. The generator (codegen.tables,
codegen.render) turns it into C; the host's engines run it as the reference."""
