"""MJCF assets of the MyBot arm, installed as the package ``mybot_env.assets``."""
