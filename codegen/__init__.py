"""balbot code generation: robot description -> CasADi model/controllers -> C and sketch."""
