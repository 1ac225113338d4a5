"""vaedmp: Dynamic Movement Primitives in the latent space of time-dependent VAEs.

Implements Chen, Karl and van der Smagt, "Dynamic Movement Primitives in Latent Space of
Time-Dependent Variational Autoencoders" (Humanoids 2016); equation numbers refer to that paper.

Notation used throughout the code:

=============  ==========================================================================
``x``          observation: a frame of joint angles, (D,) (normalised: per-joint zero mean)
``z``          latent state, (Z,) with Z = d' the latent size; ``z_dot`` its velocity
``z_goal``     latent goal: the encoding of the demonstration's final frame x_n (eq. 8)
``f``          forcing term f_t = sum_i Psi_i(t) w_i / sum_i Psi_i(t) (eq. 2-3)
``w``          forcing weights (K, Z), predicted from x_1..x_n by MLP_w (eq. 22)
``eps``        system noise eps = eps_hat w_eps, inferred from (x_{t+1}, z_t) in training (eq. 13)
``alpha``      damping constant; ``beta`` = alpha / 4 (critical damping)
``tau``        time constant (temporal scaling)
``dt``         step duration; the latent DMP uses 1 / (T - 1) (normalised duration 1)
``l_sub``      length of the training subsequences
``n_basis``    K, number of Gaussian basis functions (default 50)
``h``          width of g1's softmax output in MLP_w (eq. 22)
``c``          annealing weight c = min(1, 0.01 + t_a / T_a) (eq. 21)
=============  ==========================================================================

Shape letters: B batch, N demonstrations, T steps, L = l_sub, D joints, Z latent dims,
K basis functions, J skeleton points.
"""

__version__ = "0.1.0"
