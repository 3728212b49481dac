# The original code's network (cmakcay/interaction-mapping models/CustomCNN.py under SB3's CnnPolicy with
# net_arch=[512, dict(vf=[512], pi=[512])]): no ReLU after the third conv, a shared Linear 512 + Tanh,
# Tanh heads, SB3's orthogonal initialisation. Use: imap-train conf/interact_nav.yaml +model=original
arch: original
