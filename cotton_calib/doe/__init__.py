"""Design of experiments: the central composite design (:mod:`.design`), the quadratic response surface with
its Design-Expert ANOVA (:mod:`.surface`) and the solution set of a target angle (:mod:`.optimize`)."""
