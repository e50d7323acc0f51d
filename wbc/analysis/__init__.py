"""The paper's maths on Jacobians: manipulability, relative Jacobian, Hessian, similarity, penalties."""
