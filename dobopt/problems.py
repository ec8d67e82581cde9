def problem_to_dict(p): return {}
